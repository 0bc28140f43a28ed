# The paper's example (missions/paper.yaml) with the fewest changes that make the whole pipeline
# work: `tubeplan run` satisfies G[0,inf) !obs & F[6,12] goal1 & F[20,30] goal2 end to end, with a
# certified tube and a guarantee for every disturbance of norm at most 0.25.
#
# Kept from the paper: dynamics, disturbance (0.25 cos t, 0.25 sin t) and its bound 0.25, the
# velocity and input boxes, Lemma 1's bounds L = 2.5 and J = 1 (see `bounds` below: `check` warns
# about this L, as it should), h = 0.1, T = 1.2, Q = P = I4, R = 0.5 I2, the formula, 14 regions with
# the paper's labels (obs on R2 R4 R6 R7 R8 R10, goal1 on R5, goal2 on R11), start in R1, and the
# layout of missions/paper.yaml (a 4 x 4 grid with two empty cells).
#
# The tube is the certified LMI tube (tube.mode auto, the default): a quadratic incremental
# Lyapunov function certified on a rigorous interval enclosure of the Jacobians of f over the whole
# workspace, velocity box and input box. It keeps the position within about 0.005 and the velocity
# within about 0.05 of the nominal ones and tightens each input by about 0.52, to +-1.61. (Lemma 1
# cannot certify a usable tube here: its least input tightening, 17.3, exceeds the bound 2.125.)
#
# Changed, each for the reason given:
# 1. region centres scaled by 0.6 towards the origin, radius 0.7 -> 0.42, start (-3.8, 3.8) ->
#    R1's centre (-2.28, 2.28): with nominal inputs in +-1.61 the robot can be held at rest only
#    where 0.25 x^2 <= 1.61 and 0.25 y^2 + 0.1 tanh(x/2) <= 1.61 + 0.1 * 1.61^3, i.e. about
#    |x| <= 2.54 and |y| <= 2.8, and Algorithm 1 can end a transition only in a region where the
#    robot can be held. At 0.6 the outermost centres need 0.25 * 2.28^2 = 1.30 of the 1.61 and
#    leave the NMPC room to stop there. The paper's start cannot be held even with the full input
#    box (its drift 0.25 * 3.8^2 = 3.61 exceeds the authority 2.125). Radius 0.42 keeps the paper's
#    proportions (gaps of 1.5 - 2 * 0.42 = 0.66 between neighbours).
# 2. abstraction.dwell: 1.0 -- stay self-loops of 1 s where holding is feasible, so that a plan
#    can wait for a time window (goal1 no earlier than 6 s, goal2 no earlier than 20 s).
# 3. nmpc.nominal_reset: false (tubeplan's default) instead of the paper's (18b), which resets the
#    nominal state to the measured one at every t_k. With the reset the tube's feedback never acts
#    (the deviation is zeroed every step), and the nominal trajectory, hence Algorithm 1's
#    transition times, depend on the disturbance. Without it the ancillary feedback keeps the real
#    robot inside the tube, and the durations, the plan and its deadlines hold for every admissible
#    disturbance.
# Also: the robot radius 0.1 (not given by the paper, as in missions/paper.yaml).
tubeplan: 1
name: paper-feasible
description: The paper's Section 5 example, shrunk into the region where the robot can be held
workspace: {lower: [-5, -5], upper: [5, 5]}
robot:
  radius: 0.1
  initial: {position: [-2.28, 2.28], velocity: [0, 0]}
dynamics:
  position: [x, y]
  velocity: [v1, v2]
  input: [u1, u2]
  f:
    - 0.25*x^2 + u1
    - (0.1 - 0.1*exp(-x))/(1 + exp(-x)) + 0.25*y^2 + u2 + 0.1*u2^3
  disturbance: [0.25*cos(t), 0.25*sin(t)]
  disturbance_bound: 0.25
constraints:
  velocity: {lower: [-5, -5], upper: [5, 5]}
  input: {lower: [-2.125, -2.125], upper: [2.125, 2.125]}
# Lemma 1's bounds as the paper states them, L = 2.5 and J = 1 (kept: they are part of what is
# reproduced). L = 2.5 is the bound of d(0.25 x^2)/dx = 0.5 x over |x| <= 5, the largest entry of the
# Jacobian; its norm is a hair larger, because of the entry d(v2')/dx (up to 0.05): 2.50066 on
# samples, 2.525 by the interval enclosure. So `tubeplan check` warns that this L is not a Lipschitz
# bound on the whole domain [bound-contradicted], and that is the finding to expect. tubeplan uses
# these bounds only for Lemma 1's tube (tube.mode lemma, or auto when the LMI tube fails), never for
# the LMI tube this mission runs on, and it does not trust them: a stated bound the enclosure does
# not confirm is listed as an unproven premise and leaves Lemma 1's tube uncertified. With them,
# Lemma 1's least input tightening is the paper's 17.27 (k = 14.53, rho = 2.08); with the
# enclosure's L (leave `lipschitz` out) it is 17.55. Either is far above the input bound 2.125.
bounds: {lipschitz: 2.5, J_lower: 1.0}
nmpc:
  sampling_time: 0.1
  horizon: 1.2
  Q: [1, 1, 1, 1]
  R: [0.5, 0.5]
  P: [1, 1, 1, 1]
  nominal_reset: false
  max_transition_time: 30
abstraction: {dwell: 1.0, skip_labels: []}
regions:
  - {id: R1,  center: [ -2.28,   2.28], radius: 0.42, labels: []}
  - {id: R2,  center: [ -0.78,   2.28], radius: 0.42, labels: [obs]}
  - {id: R3,  center: [ -2.28,   0.78], radius: 0.42, labels: []}
  - {id: R4,  center: [ -0.78,   0.78], radius: 0.42, labels: [obs]}
  - {id: R5,  center: [ -2.28,  -0.72], radius: 0.42, labels: [goal1]}
  - {id: R6,  center: [  0.72,   2.28], radius: 0.42, labels: [obs]}
  - {id: R7,  center: [  0.72,   0.78], radius: 0.42, labels: [obs]}
  - {id: R8,  center: [ -0.78,  -0.72], radius: 0.42, labels: [obs]}
  - {id: R9,  center: [ -2.28,  -2.22], radius: 0.42, labels: []}
  - {id: R10, center: [  2.22,   0.78], radius: 0.42, labels: [obs]}
  - {id: R11, center: [  2.22,  -2.22], radius: 0.42, labels: [goal2]}
  - {id: R12, center: [ -0.78,  -2.22], radius: 0.42, labels: []}
  - {id: R13, center: [  2.22,   2.28], radius: 0.42, labels: []}
  - {id: R14, center: [  0.72,  -0.72], radius: 0.42, labels: []}
initial_region: R1
specification: "G[0,inf) !obs & F[6,12] goal1 & F[20,30] goal2"
