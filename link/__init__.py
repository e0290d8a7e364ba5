"""How state moves between vehicles.  Imports nothing of ours.

Link models *decide* (deliver or drop, when, and why); transports *carry*
bytes (Zenoh, MAVLink/UDP, in-memory).  Division of labour:
    names      validation of run names and vehicle ids used in keys
    model      link parameters and the per-frame decision (pure numpy)
    cells      range-limited delivery: the plane cut into cells, which a receiver hears and decides
    transport  the Transport protocol and the in-memory bus (test double)
    zenoh_transport  the real Zenoh transport and its key layout
    udp_transport  MAVLink 2 over UDP: a vehicle's port, its peers, the datagrams' filing
    udp_batch  UDP datagrams read many per system call (recvmmsg) into slots, filed as arrays
    polled     the polled subscription of a transport that drains its own sockets (UDP, byte streams)
    stream     MAVLink frames found in a byte stream (serial lines, TCP), resynchronising on noise
    pacing     a byte stream's send side held to what its line carries (and RADIO_STATUS back-off)
    endpoint   a swarm link's endpoint in ArduPilot's syntax (serial, tcp, tcpclient, udpclient)
    lines      the byte streams themselves: a serial device, a TCP server or client, opened and kept open
    stream_transport  a vehicle's swarm link on a byte stream: paced out, framed in (serial radios, modems)
"""
