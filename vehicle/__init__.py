"""One emulated AUV: kinematics, dynamics, the consensus law (pure numpy, compiled in kernels), its
MAVLink codec and the node loop.  Imports ``link`` and nothing else of ours.

Division of labour:
    kinematics  Fossen's J(eta), R_zyx, T_Theta, quaternions
    dynamics    eq. (1.1), limits and the fixed-step integrator
    consensus   eq. (1.2), one function for N vehicles and for one
    formation   H_i shapes (the paper's yuan-v7, line, circle, wedge, grid)
    wire        what a receiver decodes of a sender's state (pure)
    kernels     the hot path compiled (numba): one implementation for the simulator and every vehicle
    codec       real MAVLink 2 frames through pymavlink
    node        the per-vehicle loop: receive -> link model -> control -> integrate -> publish
"""
