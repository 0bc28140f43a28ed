# Speed benchmark: 8 regions of radius 0.5 on a grid with spacing 2.5 (56 ordered pairs).
# A mildly nonlinear double integrator whose rest states need no input (f(chi, 0, 0) = 0), so the
# stage cost of tubeplan (deviation from the holding input) and the paper's plain |u|_R coincide,
# and tubeplan and the plain baseline benchmarks/naive_baseline.py solve the same FHOCP. The tube is the
# certified LMI tube and the nominal is not reset (the defaults), so that a plan holds for every
# admissible disturbance.
tubeplan: 1
name: grid8
workspace: {lower: [-5, -5], upper: [5, 5]}
robot:
  radius: 0.1
  initial: {position: [-3.75, 1.25], velocity: [0, 0]}
dynamics:
  position: [x, y]
  velocity: [v1, v2]
  input: [u1, u2]
  f:
    - u1 + 0.1*u1^3 - 0.2*v1 + 0.1*sin(x)*v2
    - u2 + 0.1*u2^3 - 0.2*v2 + 0.1*sin(y)*v1
  disturbance: [0.05*cos(t), 0.05*sin(t)]
  disturbance_bound: 0.05
constraints:
  velocity: {lower: [-2, -2], upper: [2, 2]}
  input: {lower: [-2, -2], upper: [2, 2]}
bounds: {lipschitz: 0.5, J_lower: 1.0}
tube: {mode: auto}
nmpc:
  sampling_time: 0.1
  horizon: 1.2
  Q: [1, 1, 1, 1]
  R: [0.5, 0.5]
  P: [1, 1, 1, 1]
  terminal_epsilon: 0.15
  nominal_reset: false
  max_transition_time: 20
abstraction: {dwell: null, skip_labels: []}
regions:
  - {id: R1, center: [-3.75, 1.25], radius: 0.5, labels: []}
  - {id: R2, center: [-1.25, 1.25], radius: 0.5, labels: []}
  - {id: R3, center: [1.25, 1.25], radius: 0.5, labels: []}
  - {id: R4, center: [3.75, 1.25], radius: 0.5, labels: []}
  - {id: R5, center: [-3.75, -1.25], radius: 0.5, labels: []}
  - {id: R6, center: [-1.25, -1.25], radius: 0.5, labels: []}
  - {id: R7, center: [1.25, -1.25], radius: 0.5, labels: []}
  - {id: R8, center: [3.75, -1.25], radius: 0.5, labels: [goal]}
specification: "F goal"
