# Two robots swap the ends of a corridor: r1 starts at the west end and must reach the east end,
# r2 the other way round, and the team must have both at their new ends at once within 30 s.
# The corridor holds one robot at a time; the bay north of its middle is where one of them can
# step aside while the other passes. The pond south of the middle is never to be entered.
#
# Both robots share the dynamics, constraints and NMPC settings (a damped double integrator with a
# small disturbance, as in missions/crossing.yaml), so they are one robot type and share one tube
# and one abstraction. `tubeplan check` checks each robot, the tube of the type, that the two
# starts lie apart (with the robots' radii and tubes), and the team formula's propositions.
tubeplan: 1
name: swap
description: Two robots swap the ends of a corridor, one stepping aside into a bay
workspace: {lower: [-4, -2], upper: [4, 2]}
robots:
  - {id: r1, radius: 0.15, initial: {position: [-3, 0]}}
  - {id: r2, radius: 0.15, initial: {position: [3, 0]}}
dynamics:
  position: [x, y]
  velocity: [vx, vy]
  input: [ux, uy]
  f: [ux - 0.5*vx, uy - 0.5*vy]
  disturbance: [0.04*sin(2*t), 0.04*cos(3*t)]
  disturbance_bound: 0.06
constraints:
  velocity: {lower: [-1, -1], upper: [1, 1]}
  input: {lower: [-1.5, -1.5], upper: [1.5, 1.5]}
nmpc:
  sampling_time: 0.1
  horizon: 1.5
  Q: [1, 1, 0.5, 0.5]
  R: [0.5, 0.5]
  P: auto
abstraction: {dwell: 1.0, skip_labels: [obs]}
regions:
  - {id: west,   center: [-3, 0],   radius: 0.5,  labels: [west]}
  - {id: middle, center: [0, 0],    radius: 0.5,  labels: []}
  - {id: bay,    center: [0, 1.5],  radius: 0.45, labels: [bay]}
  - {id: pond,   center: [0, -1.45], radius: 0.5, labels: [obs]}
  - {id: east,   center: [3, 0],    radius: 0.5,  labels: [east]}
specification:
  r1: "G !obs & F[0,20] east"
  r2: "G !obs & F[0,20] west"
  team: "F[0,30] (r1.east & r2.west)"
