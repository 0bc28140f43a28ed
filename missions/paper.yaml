# The simulation example of Section 5 of Nikou & Dimarogonas, "Robust Tube-based Model Predictive
# Control for Time-constrained Robot Navigation", taken as stated in the paper.
#
# Not given by the paper, chosen here:
# - the robot radius (0.1);
# - the region centres of Fig. 3: only "14 regions of radius 0.7 in [-5,5]^2" with the labels
#   below are known. The centres sit on a grid with spacing 2.5, so that two regions are at least
#   2.5 - 2*0.7 = 1.1 apart, more than the 2r + 2 e_radius = 0.98 the least Lemma 1 tube needs
#   (Assumption 4), and the paper's run R1 -> R3 -> R5 -> R9 -> R12 -> R11 never passes an obstacle.
#
# `tubeplan check` reports this mission infeasible (exit status 1), for physical reasons only: the
# start (-3.8, 3.8) and every region with |x| > 2.915 or |y| > ~3.5 cannot be held at rest even with
# the full input box, and with the tube's input tightening the limit is |x| <= ~2.54. The tube itself
# is certified: the LMI tube (mode: auto) tightens each input by about 0.52. Lemma 1, as in the
# paper, cannot certify a usable tube here: its least input tightening, about 17.3, exceeds the input
# bound 2.125 (`tube: {mode: lemma}` shows it).
tubeplan: 1
name: paper-example
description: Section 5 of the paper (Fig. 3 workspace with plausible region centres)
workspace: {lower: [-5, -5], upper: [5, 5]}
robot:
  radius: 0.1
  initial: {position: [-3.8, 3.8], velocity: [0, 0]}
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
tube: {mode: auto}
nmpc:
  sampling_time: 0.1
  horizon: 1.2
  Q: [1, 1, 1, 1]
  R: [0.5, 0.5]
  P: [1, 1, 1, 1]
  nominal_reset: true               # the paper's (18b); plans then hold for the simulated disturbance only
  max_transition_time: 30
abstraction: {dwell: null, skip_labels: []}
regions:
  - {id: R1,  center: [-3.8,  3.8], radius: 0.7, labels: []}
  - {id: R2,  center: [-1.3,  3.8], radius: 0.7, labels: [obs]}
  - {id: R3,  center: [-3.8,  1.3], radius: 0.7, labels: []}
  - {id: R4,  center: [-1.3,  1.3], radius: 0.7, labels: [obs]}
  - {id: R5,  center: [-3.8, -1.2], radius: 0.7, labels: [goal1]}
  - {id: R6,  center: [ 1.2,  3.8], radius: 0.7, labels: [obs]}
  - {id: R7,  center: [ 1.2,  1.3], radius: 0.7, labels: [obs]}
  - {id: R8,  center: [-1.3, -1.2], radius: 0.7, labels: [obs]}
  - {id: R9,  center: [-3.8, -3.7], radius: 0.7, labels: []}
  - {id: R10, center: [ 3.7,  1.3], radius: 0.7, labels: [obs]}
  - {id: R11, center: [ 3.7, -3.7], radius: 0.7, labels: [goal2]}
  - {id: R12, center: [-1.3, -3.7], radius: 0.7, labels: []}
  - {id: R13, center: [ 3.7,  3.8], radius: 0.7, labels: []}
  - {id: R14, center: [ 1.2, -1.2], radius: 0.7, labels: []}
initial_region: R1
specification: "G[0,inf) !obs & F[6,12] goal1 & F[20,30] goal2"
