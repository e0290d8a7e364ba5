"""Entry point of one vehicle process: ``python -m swarm_emu.up.vehicle_main CONFIG.json``.

The composition root of a child: reads the JSON the orchestrator wrote,
ties itself to the parent (PR_SET_PDEATHSIG: the kernel kills it if the
orchestrator dies, even by SIGKILL), opens its own Zenoh client session,
and runs ``vehicle.loop.VehicleLoop``.  It writes, flushed as it goes:

    vehicles/<id>.csv        its samples (the trajectory rows), line-buffered
    vehicle-<id>.tlog        every frame it sent, timestamped (pymavlink's mavlogdump reads it)
    vehicles/<id>.stats.json its final counters

Exit codes: 0 done or stopped, 3 the transport could not be opened, 4 parent gone.
"""

from __future__ import annotations

import collections
import json
import os
import resource
import signal
import struct
import sys
import time
from pathlib import Path
from typing import BinaryIO, cast

import numpy as np

from link.endpoint import parse_endpoint
from link.model import DECISION_DTYPE
from link.pacing import Pacer
from link.stream_transport import StreamTransport, line_bytes_per_s, open_line
from link.transport import Keys, Transport, TransportError
from link.udp_transport import PortPlan, UdpTransport, bind_udp, join_group, multicast_sender
from swarm_emu.results.runfolder import TRAJECTORY_HEADER, TRAJECTORY_RECORD_FLOATS, trajectory_lines
from swarm_emu.scenario.keyfile import read_key
from swarm_emu.scenario.spec import CELLS_PORT_OFFSET, MULTICAST_GROUP
from swarm_emu.scenario.swarmlink import endpoint_of, fill
from swarm_emu.scenario.vehicles import from_child_config
from swarm_emu.up.access import AUTH_ENV
from swarm_emu.up.mavlink_plan import frames_on_udp, needs_udp
from swarm_emu.up.member import ExternalMember
from swarm_emu.up.placement import batch_scheduling
from swarm_emu.up.procinfo import memory_mb, peak_rss_mb
from swarm_emu.up.runclock import RUN_CLOCKS
from swarm_emu.up.spawner import die_with_parent
from vehicle.ground import GroundStation
from vehicle.kernels import count_kernel_loads
from vehicle.loop import Recorder, VehicleLoop, status_period_s
from vehicle.node import Node
from vehicle.records import RX_DTYPE
from vehicle.signing import Signer, Verifier

# (a frame a comms stack under test delivered is a vehicle.records.RX_DTYPE record in vehicles/<id>.rx.bin)
CONNECT_RETRY_S = 10.0


class FileRecorder(Recorder):
    """Trajectory rows, tlog frames and link decisions, held in memory and written whole (rows and
    frames never split) at each ``flush``: the loop flushes every half second (``flush_every_s``) and
    on any way out but SIGKILL, so a kill -9 loses at most that much; a write per step was a tenth of
    a vehicle's CPU at forty vehicles."""

    def __init__(self, folder: Path, vid: int, append: bool = False):
        """``append``: a new process of a vehicle that was killed carries on its files (nothing the
        last one recorded is lost; a torn last line of it is left for the readers to skip)."""
        (folder / "vehicles").mkdir(parents=True, exist_ok=True)
        self.vid, self.folder = vid, folder
        self.rx: BinaryIO | None = None
        mode = "a" if append else "w"
        self.csv = open(folder / "vehicles" / f"{vid}.csv", mode, encoding="utf-8")
        if append:
            self.csv.write("\n")  # ends a torn last line of the killed process (an empty line is skipped)
        else:
            self.csv.write(TRAJECTORY_HEADER + "\n")
        self.csv.flush()
        # the same rows as float64 records (runfolder.TRAJECTORY_RECORD_FLOATS), for the close to read
        # without parsing text (runfolder.merge_vehicle_records; a torn tail is cut off, as the link's)
        self.traj = open(folder / "vehicles" / f"{vid}.traj.bin", mode + "b")
        if append:
            self.traj.truncate(self.traj.tell() - self.traj.tell() % (8 * TRAJECTORY_RECORD_FLOATS))
        self._trajs: list[bytes] = []
        self.tlog = open(folder / f"vehicle-{vid}.tlog", mode + "b", buffering=0)
        # link decisions: link.model.DECISION_DTYPE records, appended whole (a new process goes on after
        # the last whole record of the one before: a torn tail is cut off first)
        self.link = open(folder / "vehicles" / f"{vid}.link.bin", mode + "b")
        if append:
            self.link.truncate(self.link.tell() - self.link.tell() % DECISION_DTYPE.itemsize)
        self.events_file = open(folder / "vehicles" / f"{vid}.events.jsonl", mode, encoding="utf-8")
        if append:
            self.events_file.write("\n")
        self._events: list[str] = []
        self._rows: list[str] = []
        self._frames: collections.deque = collections.deque()  # (appended by a stream's service thread too)
        self._links: list[bytes] = []

    def samples(self, rows: np.ndarray) -> None:
        # trajectory.csv's lines (runfolder.trajectory_lines: numbers that read back exactly), many at once
        self._rows.append(trajectory_lines(rows[:, 0].tolist(), [self.vid] * len(rows), rows[:, 1:]))
        self._trajs.append(np.ascontiguousarray(rows, dtype=np.float64).tobytes())

    def frame(self, data: bytes, t_unix_s: float) -> None:
        self._frames.append((t_unix_s, data))

    def events(self, events: list[dict]) -> None:
        self._events.extend(json.dumps(e) + "\n" for e in events)

    def decisions(self, records: np.ndarray) -> None:
        self._links.append(records.tobytes())

    def arrivals(self, items: list[tuple[int, bytes]]) -> None:
        """vehicles/<id>.rx.bin: per frame a comms stack delivered, (receive ns, sysid, seq, code, length,
        time_usec) as ``RX_DTYPE`` records: decoded here in one batch, every half second."""
        from vehicle import framing
        from vehicle.codec import CRC_EXTRA

        frames = [d for _, d in items]
        lens = np.fromiter(map(len, frames), dtype=np.int64, count=len(frames))
        starts = np.concatenate([[0], np.cumsum(lens)[:-1]]).astype(np.int64)
        code, sysid, seq, tus, _ = framing.odometry_k(
            np.frombuffer(b"".join(frames), dtype=np.uint8), starts, lens, CRC_EXTRA
        )
        rec = np.zeros(len(frames), dtype=RX_DTYPE)
        rec["ns"] = [t for t, _ in items]
        rec["sysid"] = [d[5] if len(d) > 5 else 0 for d in frames]
        rec["seq"], rec["code"], rec["len"] = seq, code, np.minimum(lens, 65535)
        rec["tus"] = np.where(code == framing.OK, tus, -1)
        if self.rx is None:
            self.rx = open(self.folder / "vehicles" / f"{self.vid}.rx.bin", "ab")  # noqa: SIM115 - closed in close()
        self.rx.write(rec.tobytes())

    def flush(self) -> None:
        if self._rows:
            self.csv.write("".join(self._rows))
            self.csv.flush()
            self._rows = []
            self.traj.write(b"".join(self._trajs))
            self.traj.flush()
            self._trajs = []
        if self._frames:
            frames, take = self._frames, self._frames.popleft
            self.tlog.write(
                b"".join(struct.pack(">Q", int(t * 1e6)) + f for t, f in (take() for _ in range(len(frames))))
            )
        if self._links:
            self.link.write(b"".join(self._links))
            self.link.flush()
            self._links = []
        if self._events:
            self.events_file.write("".join(self._events))
            self.events_file.flush()
            self._events = []

    def close(self) -> None:
        self.flush()
        self.csv.close()
        self.traj.close()
        self.tlog.close()
        if self.rx is not None:
            self.rx.close()
        self.link.close()
        self.events_file.close()


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m swarm_emu.up.vehicle_main CONFIG.json", file=sys.stderr)
        return 2
    die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the orchestrator's to handle
    loads = count_kernel_loads()  # (what this process compiles or loads itself: nothing, forked warm)
    cfg = json.loads(Path(argv[0]).read_text())
    folder = Path(cfg["folder"])
    sc, ncfg = from_child_config(cfg)
    signer, verifier = _signing(sc, ncfg.vid)
    batched = RUN_CLOCKS[sc.clock].batch_scheduled and batch_scheduling()  # (before any thread is started)
    node = Node(ncfg, np.array(cfg["eta0"]), np.array(cfg["eta_dot0"]), verifier=verifier)
    join = cfg.get("join")  # a new process of a killed vehicle (a kill or restart fault)
    if join is not None and join.get("k") is not None:
        node.k = int(join["k"])  # lockstep: its first step
    from link.zenoh_transport import ZenohTransport

    keys = Keys(sc.name)
    try:  # the vehicle's MAVLink endpoints first: a port in use is a one-line error, before anything is opened
        udp = _udp_endpoint(sc, node.vid, keys)
        stream = _stream_endpoint(sc, node.vid, keys)
        member = _member(sc, node)
    except TransportError as e:
        print(f"vehicle {cfg['vid']}: {e}", file=sys.stderr)
        return 3
    user, _, password = (os.environ.pop(AUTH_ENV, "") or "").partition(":")  # not passed on to anything
    give_up = time.monotonic() + CONNECT_RETRY_S  # the embedded router may still be coming up
    while True:
        try:
            control = ZenohTransport(connect=cfg["endpoint"], user=user or None, password=password or None)
            break
        except TransportError as e:
            if time.monotonic() > give_up:
                print(f"vehicle {cfg['vid']}: {e}", file=sys.stderr)
                return 3
            time.sleep(0.1)
    if udp is not None:
        udp.control = control
    if stream is not None:
        stream.control = control
    transport = stream or (udp if sc.transport == "mavlink" else control)
    assert transport is not None  # (the control session opened above, or the vehicle exited 3)
    rec = FileRecorder(folder, node.vid, append=join is not None)
    ground = None
    if udp is not None:  # (with no ground station, what comes to the port is still parsed and counted)
        ground = GroundStation(
            node,
            sc.mavlink.gcs_addr,
            udp.send_to,
            signer=signer,
            verifier=verifier,
            serve=sc.mavlink.gcs_addr is not None,
            control=sc.gcs_control,
        )
        ground.radio_off_allowed = RUN_CLOCKS[sc.clock].radio_off
    loop = VehicleLoop(
        node,
        transport,
        keys,
        rec,
        rate_hz=sc.rate_hz,
        clock=sc.clock,
        status_every_s=status_period_s(sc.count),
        signer=signer,
        ground=ground,
        ground_port=udp if ground is not None else None,
        early_publish=sc.link.external is None
        and stream is None
        and (sc.mavlink.via is None or sc.transport != "mavlink"),
        gcs_key=sc.transport == "zenoh",
        join=join,
        zenoh_stack=sc.link.external is not None and sc.link.external.zenoh,
    )
    ext = sc.link.external
    if ext is not None:  # a comms stack under test: what it delivers measured, the truth fed to it
        if not ext.zenoh:
            loop.stamped = stream or udp
        loop.truth_key = f"swarm/{sc.name}/{node.vid}/truth"
        if ext.truth_addr is not None and udp is not None:
            loop.truth_to = (ext.truth_addr, udp.send_to)
    loop.member = member  # (a real vehicle's stand-in: swarm_emu.up.member)
    loop.kernel_loads = loads
    loop.host = cfg.get("host")  # (across hosts: swarm_emu.up.hostagent)
    if stream is not None:  # the tlog has each frame when it went on the line (real time only)
        stream.on_written = lambda f: rec.frame(f, time.time())
    if ground is not None:  # its frames on the loop's tlog clock (the scenario's, in lockstep)
        ground._record = lambda f: rec.frame(f, loop.strategy.tlog_time())

    def on_term(signum, frame):
        loop.stop = True

    signal.signal(signal.SIGTERM, on_term)
    profile = os.environ.get("SWARM_EMU_PROFILE")  # a folder: dump a cProfile of each vehicle there
    try:
        if profile:
            import cProfile

            prof = cProfile.Profile(time.thread_time)  # CPU time: forty processes on two cores are preempted often
            final = prof.runcall(loop.run)
            prof.dump_stats(str(Path(profile) / f"vehicle-{node.vid}.prof"))
        else:
            final = loop.run()
    finally:
        rec.close()
    ru = resource.getrusage(resource.RUSAGE_SELF)
    final["cpu_s"] = ru.ru_utime + ru.ru_stime
    final["cpu_main_thread_s"] = time.thread_time()  # our Python; the rest is Zenoh's threads
    final["maxrss_mb"] = peak_rss_mb()
    final["sched_batch"] = batched
    final.update(memory_mb())  # (rss, pss, uss now: the fork server's shared pages counted once in pss)
    if member is not None:
        member.close()  # (a blackout still on at the end counted to it)
        final["external"] = dict(member.counts)
    (folder / "vehicles" / f"{node.vid}.stats.json").write_text(json.dumps(final, indent=1))
    for t in {id(x): x for x in (transport, stream, udp, control) if x is not None}.values():
        t.close()
    return 0


def _signing(sc, vid: int):
    """The vehicle's Signer and Verifier, from the scenario's key file; (None, None) without one."""
    if sc.signing.key_file is None:
        return None, None
    key = read_key(sc.signing.key_file)  # (checked when the scenario was loaded)
    return Signer(key, link_id=vid & 0xFF), Verifier(key, require=sc.signing.require)


def _udp_endpoint(sc, vid: int, keys: Keys) -> UdpTransport | None:
    """The vehicle's MAVLink endpoint on its port of the plan (``mavlink.base_port``, set by the orchestrator),
    if frames go over UDP or a ground station is to see it; its control transport is set once open."""
    m = sc.mavlink
    if not needs_udp(sc):
        return None
    plan = PortPlan(m.host, m.base_port)
    sock = bind_udp(m.host, plan.port_of(vid), f"vehicle {vid}'s port of mavlink.base_port {m.base_port}")
    ids = sc.ids
    group = None
    ext = sc.link.external
    udp_stack = ext is not None and not ext.zenoh
    trusted = None
    if frames_on_udp(sc):
        members = set(ids)
        if ext is not None:  # a comms stack under test: frames to it, what it delivers taken and measured
            peers = [ext.addr_of(vid)]
            trusted = {ext.addr_of(v) for v in ids}
        elif m.via_addr:
            peers = [m.via_addr]
        elif sc.link.cells is not None and sc.clock == "realtime":  # (to the cells' groups only: put_cell)
            peers = []
        elif m.fanout == "multicast":  # one datagram a frame; every vehicle hears the group (via: the router's)
            multicast_sender(sock, m.host)
            group = join_group(m.host, MULTICAST_GROUP, m.base_port)
            peers = [(MULTICAST_GROUP, m.base_port)]
        else:
            peers = [plan.addr_of(v) for v in ids if v != vid]
    else:
        peers, members = [], set()
    return UdpTransport(
        sock,
        peers=peers,
        frames_key=keys.frames(vid),
        key_of=keys.frames,
        members=members,
        control=cast(Transport, None),
        sources={plan.addr_of(v): v for v in ids},
        via=m.via_addr,
        unchecked_key=keys.unchecked_frames,
        group_sock=group,
        trusted=trusted,
        stamp=udp_stack and frames_on_udp(sc),
        trust_any=udp_stack,
        # range-limited delivery: the cells' multicast groups, on the port past every sysid's of the block
        cells_at=(m.host, m.base_port + CELLS_PORT_OFFSET) if sc.link.cells is not None and frames_on_udp(sc) else None,
    )


def _member(sc, node) -> ExternalMember | None:
    """The real vehicle this process stands in for (``vehicles.external``), its endpoint opened; else None."""
    spec = next((m for m in sc.vehicles.external if m.id == node.vid), None)
    if spec is None:
        return None
    return ExternalMember(spec, open_line(parse_endpoint(fill(spec.endpoint, spec.id, sc.name))), node)


def _stream_endpoint(sc, vid: int, keys: Keys) -> StreamTransport | None:
    """The vehicle's swarm link on a byte stream (``mavlink.swarm_link``), opened and paced; None on UDP."""
    sl = sc.mavlink.swarm_link
    if sl is None:
        return None
    ep = endpoint_of(sc, vid)  # (checked when the scenario was loaded)
    pacer = Pacer(line_bytes_per_s(ep, sl.line_bytes_per_s), queue_frames=sl.queue_frames, tx_rate_hz=sl.tx_rate_hz)
    ext = sc.link.external
    return StreamTransport(
        open_line(ep),
        frames_key=keys.frames(vid),
        key_of=keys.frames,
        members=set(sc.ids),
        control=None,
        pacer=pacer,
        stamp=ext is not None,
        radio_status=sl.radio_status,
    ).start()


if __name__ == "__main__":
    sys.exit(main())
