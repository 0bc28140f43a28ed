# Crossing: a wall stands squarely across the straight line from home to the goal. Reach the goal
# within 8 s, come home again and again, and never touch the wall: `G !obs & F[0,8] goal & G F home`.
#
# What it shows: transitions that must go round an obstacle. The wall, a disc 2 m wide, is centred
# on the segment home -> goal, so the NMPC of that pair (which keeps clear of every region other
# than source and target) has to steer the robot round it; the plan is the cycle home -> goal ->
# home, and each leg skirts the tube-grown wall.
#
# Choices, each for the reason given:
# - dynamics, boxes and NMPC as in missions/warehouse.yaml: a damped double integrator whose
#   velocity box |v_i| <= 1 is active, so the detour costs time at top speed.
# - north, a plain region 2.2 m north of the wall's centre, offers a way round through a region:
#   home -> north -> goal (4.2 s + 4.2 s) is longer than the transition home -> goal that goes
#   round the wall on its own (7.2 s), so the least-duration plan takes the latter. It also makes
#   the layout asymmetric: without it, the FHOCP started from rest on the wall's axis has no side to
#   prefer, fails in front of the wall, and both pairs are rejected.
# - F[0,8] goal: room for the transition round the wall (met at 7.2 s, 0.8 s slack), so that the
#   verdict turns on the geometry rather than on the clock. Each leg passes the wall about 2 cm
#   outside its tube-grown ball, and the plan holds for every admissible disturbance.
# - the wall is an obstacle, never a source or target (abstraction.skip_labels): 6 pairs.
tubeplan: 1
name: crossing
description: Cross to the goal round a wall that stands across the direct path, and come back
workspace: {lower: [-4, -3], upper: [4, 3]}
robot:
  radius: 0.1
  initial: {position: [-2.8, 0]}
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
abstraction: {skip_labels: [obs]}
regions:
  - {id: home,  center: [-2.8, 0], radius: 0.5, labels: [home]}
  - {id: wall,  center: [0, 0],    radius: 1.0, labels: [obs]}
  - {id: north, center: [0, 2.2],  radius: 0.5, labels: []}
  - {id: goal,  center: [2.8, 0],  radius: 0.5, labels: [goal]}
specification: "G !obs & F[0,8] goal & G F home"
