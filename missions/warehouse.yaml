# Warehouse: pick at a shelf, drop at the packing station within 9.8 s of every pick, recharge, and
# do it again forever, never touching the rack in the middle of the floor:
# `G !obs & F[0,15] pick & G(pick -> F[0,9.8] drop) & G F charge & G F pick`.
#
# What it shows: a plan whose timing leaves no room, kept when executed. The least-duration run
# is the cycle dock -> shelf_b -> pack -> charger -> dock (24.3 s), and its only pick -> drop leg,
# shelf_b -> pack, takes 9.8 s in the WTS: the window F[0,9.8] drop closes exactly when the plan
# arrives (slack 0 s). Every transition ends with the nominal docked at rest at its target's
# centre and the next one starts there, so each executed leg lasts what the WTS says, whatever
# the previous leg and the disturbance: `tubeplan run` reports SATISFIED for all admissible
# disturbances, every arrival on schedule. The rack stands 0.21 m off the straight line
# shelf_b -> pack, and the velocity box is active on the long legs: the nominal's continuous path
# keeps the tube-grown rack and the tightened velocity box, also between sampling instants.
#
# Choices, each for the reason given:
# - dynamics: a damped double integrator f = u - 0.5 v with a small disturbance (|d| <= 0.06);
#   the input box +-1.5 alone would allow 3 m/s, so the velocity box |v_i| <= 1 is active on the
#   long legs (the robot cruises at its top speed, about 97 % of the bound).
# - layout (10 m x 7 m floor): the shelves on the west wall, the packing station and the charger on
#   the east wall, 8.2 m from the shelves, so a pick -> drop leg lasts about 9.8 s; with the dock,
#   two plain regions (office, staging) and the rack they make eight. The window's 9.8 s is that
#   leg's duration, so that the window closes on the plan's arrival.
# - rack: a disc 0.8 m wide (radius 0.4) at (0, -0.4), 0.21 m from the straight line
#   shelf_b -> pack and on the line office -> staging: both transitions must bend round it. It is
#   an obstacle, never a source or target (abstraction.skip_labels), which leaves 42 pairs.
# - F[0,15] pick: the first pick comes early (3.3 s, at shelf_b); G F charge and G F pick make the
#   plan a cycle through the charger and a shelf.
tubeplan: 1
name: warehouse
description: A warehouse robot picks at a shelf, drops at the packing station within 9.8 s and recharges
workspace: {lower: [-5, -3.5], upper: [5, 3.5]}
robot:
  radius: 0.1
  initial: {position: [-2, -2.6]}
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
  - {id: dock,    center: [-2, -2.6],  radius: 0.5, labels: []}
  - {id: shelf_a, center: [-4, 1.2],   radius: 0.5, labels: [pick]}
  - {id: shelf_b, center: [-4, -1.2],  radius: 0.5, labels: [pick]}
  - {id: pack,    center: [4.2, 0],    radius: 0.5, labels: [drop]}
  - {id: charger, center: [4, 2.4],    radius: 0.5, labels: [charge]}
  - {id: office,  center: [0, 2.6],    radius: 0.5, labels: []}
  - {id: staging, center: [0, -2.6],   radius: 0.5, labels: []}
  - {id: rack,    center: [0, -0.4],   radius: 0.4, labels: [obs]}
specification: "G !obs & F[0,15] pick & G(pick -> F[0,9.8] drop) & G F charge & G F pick"
