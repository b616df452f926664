"""Controllers for the afm-twin stage: damping and tracking loops, input shaping, inversion.

Modules (one concept each): see the package listing; every controller that runs in a
simulation is a discrete-time state-space object with explicit state that serves both the
MuJoCo runner and the pure LTI simulation.
"""
