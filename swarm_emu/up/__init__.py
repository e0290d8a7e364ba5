"""`swarm-emu up`: one OS process per vehicle, supervised.

    orchestrator   run_up(sc): router, fork server and swarm as scoped resources, supervision
    collect        what the vehicles leave, gathered into the run folder, and the run closed
    access         the embedded router's authentication and access control, per run
    vehicle_main   the entry point of one vehicle process
    zygote         the fork server: imports and compiled kernels warmed once, vehicles forked from it
    spawner        how the orchestrator starts vehicles (forked, or an interpreter each)
    children       the vehicle processes a run owns: started, pinned, polled for their exit, stopped
    placement      CPU pinning of the vehicles and the embedded router
    status         the orchestrator's view of the vehicles' status messages
    procinfo       a process's memory (RSS, PSS, USS) and the machine's
    hostcpu        the machine's cores over a run: busy, and taken by a hypervisor (steal)
    procfaults     process faults (kill, restart, freeze) and adversaries, on the orchestrator's clock
    runclock       how a run keeps time for the orchestrator: lockstep or real time, one strategy each
    attack         `swarm-emu attack`: hostile datagrams to a running swarm's UDP ports
    commands       the command line of `up`, and of the tools beside a running one (inject, clear,
                   status, attack, view, keygen)
    view           `swarm-emu view`: a running swarm live in Foxglove, a read-only WebSocket server
    mavlink_plan   the MAVLink/UDP port plan: each vehicle's port, peers and ground station
    stream_plan    swarm links on byte streams: each device and port checked, the offered load said
    member         a real vehicle as a member of the formation, from the process that stands in for it
    control        inject, clear and status: requests checked and answered by the orchestrator
    hosts          one swarm across several hosts (--scheduler): the plan, supervision, clocks, records
    hostagent      the long-running Dask task on each host: its router and its vehicles
    tls            across hosts: the run's own TLS authority and the core's certificate

Imports nothing of ``swarm_emu.sim``: what both need is in ``scenario`` and ``results``.
"""
