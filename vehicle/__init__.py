"""One emulated AUV: kinematics, dynamics, the consensus law (pure numpy, compiled in kernels), its
MAVLink codec and the node loop.  Imports ``link`` and nothing else of ours.

Division of labour:
    kinematics  Fossen's J(eta), R_zyx, T_Theta, quaternions
    dynamics    eq. (1.1), limits and the fixed-step integrator
    consensus   eq. (1.2), one function for N vehicles and for one
    formation   H_i shapes (the paper's yuan-v7, line, circle, wedge, grid)
    wire        what a receiver decodes of a sender's state (pure)
    jitenv      what a process needs before numba's first kernel: scalar libm, a cheap BLAS probe
    kernels     the hot path compiled (numba): one implementation for the simulator and every vehicle
    framing     MAVLink 2 ODOMETRY/HEARTBEAT packed and decoded compiled, byte for byte as pymavlink
    codec       real MAVLink 2 frames: pymavlink's definitions, encoder and robust parser
    node        one vehicle's step logic: receive -> link model -> control -> integrate
    records     what a vehicle keeps of its run: ages of the states it used, its own samples
    loop        the node driven by a clock over a transport: what both clocks share
    clock       the Clock (lockstep or real time), decided once, its two strategies, and the narrow
                protocol each side sees of the other (StepHost, Strategy)
    loopstats   what a loop measures of itself (lateness, delivery error rings, percentiles)
    delivery    the reference link path of one receiver (ReferenceLink), which rxlink is held to
    held        the frames an ideal link holds, heard and not yet due
    rxlink      the compiled link path of one receiver (decide, deliver), held to link.model's reference
    linkbatch   one frame's fate at many receivers, compiled (shared with swarm-emu channel)
    faults      a vehicle's faults and the link faults it applies to what it hears
    signing     MAVLink 2 signing: sign, verify before the timestamp counts, replay windows
    ground      the ground-station side: streams out, commands in, who may change what
    gcs_streams the ground-station messages packed (ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT ...)
    gcs_access  the authorisation default for ground-station commands (signed, or open)
    params      the vehicle's MAVLink parameters: names, bounds, what a set changes
"""
