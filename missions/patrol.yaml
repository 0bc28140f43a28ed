# Patrol: visit the two stations a and b again and again, forever, never entering the pond.
# Shows an accepting cycle: `synth` returns a lasso whose cycle goes a -> ... -> b -> ... -> a,
# and `execute` replays the cycle until it has been seen twice. The tube is the certified LMI tube
# (tube.mode auto, the default), so the plan holds for every disturbance of norm at most 0.075.
tubeplan: 1
name: patrol
description: A damped robot with a weak position coupling patrols two stations around a pond
workspace: {lower: [-3, -3], upper: [3, 3]}
robot:
  radius: 0.1
  initial: {position: [-2, -2]}
dynamics:
  position: [x, y]
  velocity: [vx, vy]
  input: [ux, uy]
  f:
    - ux - 0.5*vx + 0.1*sin(y)
    - uy - 0.5*vy + 0.1*sin(x)
  disturbance: [0.05*sin(2*t), 0.05*cos(3*t)]
  disturbance_bound: 0.075
constraints:
  velocity: {lower: [-2, -2], upper: [2, 2]}
  input: {lower: [-1.5, -1.5], upper: [1.5, 1.5]}
nmpc:
  sampling_time: 0.1
  horizon: 1.5
  Q: [1, 1, 0.5, 0.5]
  R: [0.5, 0.5]
  P: auto
regions:
  - {id: home,  center: [-2, -2],   radius: 0.5, labels: []}
  - {id: a,     center: [-2, 1.5],  radius: 0.5, labels: [a]}
  - {id: b,     center: [1.5, -2],  radius: 0.5, labels: [b]}
  - {id: pond,  center: [0, 0],     radius: 0.7, labels: [obs]}
  - {id: shed,  center: [1.5, 1.5], radius: 0.5, labels: []}
specification: "G !obs & G F a & G F b"
