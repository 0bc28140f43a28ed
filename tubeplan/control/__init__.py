"""The control side: interval enclosures, dynamics, the LMI tube, the FHOCP and the closed loop.

Owns the nominal dynamics and their enclosures, the bounds on motion, the feedback gain and tube
(from LMIs), the finite-horizon optimal control problem and its solver backends, the terminal
docking controller, Algorithm 1's closed loop, and the adversarial disturbances. Nothing here
knows about formulas.

May import: tubeplan.core, tubeplan.model.
"""
