"""How state moves between vehicles.  Imports nothing of ours.

Link models *decide* (deliver or drop, when, and why); transports *carry*
bytes (Zenoh, in-memory).  Division of labour:
    names      validation of run names and vehicle ids used in keys
    model      link parameters and the per-frame decision (pure numpy)
    transport  the Transport protocol and the in-memory bus (test double)
    zenoh_transport  the real Zenoh transport and its key layout
"""
