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

import ctypes
import json
import os
import resource
import signal
import struct
import sys
import time
from pathlib import Path

import numpy as np

from link.transport import Keys, TransportError
from swarm_emu.results.linkstats import decision_lines
from swarm_emu.results.runfolder import TRAJECTORY_HEADER
from swarm_emu.scenario.vehicles import from_child_config
from swarm_emu.up.access import AUTH_ENV
from swarm_emu.up.procinfo import peak_rss_mb
from vehicle.loop import Recorder, VehicleLoop
from vehicle.node import Node

PR_SET_PDEATHSIG = 1
CONNECT_RETRY_S = 10.0


def _die_with_parent() -> None:
    parent = os.environ.get("SWARM_EMU_PARENT_PID")
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the orchestrator's process group still ends us
        pass
    if parent and os.getppid() != int(parent):  # the parent died before prctl took effect
        sys.exit(4)


class FileRecorder(Recorder):
    """Trajectory rows, tlog frames and link decisions, held in memory and written whole (rows and
    frames never split) at each ``flush``: the loop flushes every half second (``flush_every_s``) and
    on any way out but SIGKILL, so a kill -9 loses at most that much; a write per step was a tenth of
    a vehicle's CPU at forty vehicles."""

    def __init__(self, folder: Path, vid: int):
        (folder / "vehicles").mkdir(parents=True, exist_ok=True)
        self.vid = vid
        self.csv = open(folder / "vehicles" / f"{vid}.csv", "w", encoding="utf-8")
        self.csv.write(TRAJECTORY_HEADER + "\n")
        self.csv.flush()
        self.tlog = open(folder / f"vehicle-{vid}.tlog", "wb", buffering=0)
        self.link = open(folder / "vehicles" / f"{vid}.link.jsonl", "w", encoding="utf-8")
        self._rows: list[str] = []
        self._frames: list[bytes] = []
        self._links: list[str] = []

    def samples(self, rows: np.ndarray) -> None:
        # the lines of runfolder.trajectory_rows (repr floats read back exactly), many at once
        vid = str(self.vid)
        self._rows.extend(f"{r[0]!r},{vid},{','.join(map(repr, r[1:]))}\n" for r in rows.tolist())

    def frame(self, data: bytes) -> None:
        self._frames.append((time.time(), data))

    def decisions(self, decided: list, arrival_drops: list) -> None:
        self._links.append(decision_lines(decided, arrival_drops))

    def flush(self) -> None:
        if self._rows:
            self.csv.write("".join(self._rows))
            self.csv.flush()
            self._rows = []
        if self._frames:
            self.tlog.write(b"".join(struct.pack(">Q", int(t * 1e6)) + f for t, f in self._frames))
            self._frames = []
        if self._links:
            self.link.write("".join(self._links))
            self.link.flush()
            self._links = []

    def close(self) -> None:
        self.flush()
        self.csv.close()
        self.tlog.close()
        self.link.close()


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m swarm_emu.up.vehicle_main CONFIG.json", file=sys.stderr)
        return 2
    _die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the orchestrator's to handle
    cfg = json.loads(Path(argv[0]).read_text())
    folder = Path(cfg["folder"])
    sc, ncfg = from_child_config(cfg)
    node = Node(ncfg, np.array(cfg["eta0"]), np.array(cfg["eta_dot0"]))
    from link.zenoh_transport import ZenohTransport

    user, _, password = (os.environ.pop(AUTH_ENV, "") or "").partition(":")  # not passed on to anything
    give_up = time.monotonic() + CONNECT_RETRY_S  # the embedded router may still be coming up
    while True:
        try:
            transport = ZenohTransport(connect=cfg["endpoint"], user=user or None, password=password or None)
            break
        except TransportError as e:
            if time.monotonic() > give_up:
                print(f"vehicle {cfg['vid']}: {e}", file=sys.stderr)
                return 3
            time.sleep(0.1)
    rec = FileRecorder(folder, node.vid)
    loop = VehicleLoop(node, transport, Keys(sc.name), rec, rate_hz=sc.rate_hz, clock=sc.clock)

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
    (folder / "vehicles" / f"{node.vid}.stats.json").write_text(json.dumps(final, indent=1))
    transport.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
