"""``swarm-emu view RUN``: a running swarm live in Foxglove, over its WebSocket protocol (read-only).

It joins the run's router with the run's external credentials, as any tool does, and only listens: to
the vehicles' state frames (``swarm/<run>/*/mavlink``, as sent: 50 Hz at the default rate) and to the
run's events.  It serves the topics of run.mcap (swarm_emu.results.mcapfile), JSON-encoded with the
same schemas, on ``ws://HOST:PORT`` (Foxglove: *Open connection > Foxglove WebSocket*):

    /vehicle/<id>/pose   each state frame a vehicle sends, as it arrives
    /tf, /scene, /swarm/metrics   at SCENE_HZ, from the newest state of each vehicle

The server advertises no capability (no client publishing, parameters or services): a viewer cannot
steer anything, and it listens on loopback unless ``--host`` says otherwise.  A run over MAVLink/UDP
keeps its frames off Zenoh: the view then has each vehicle's status (4 Hz) instead.  It ends when the
run does (its run_end event, or SILENT_END_S without a state after some: a run killed outright), on
Ctrl-C or SIGTERM, or after ``--duration-s``.  ``swarm-emu up --view`` starts one beside the run.
"""

from __future__ import annotations

import json
import signal
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from swarm_emu.errors import InputError, RunError
from swarm_emu.results.mcapfile import _WORLD_TO_NED, SCHEMAS, _scene, _stamp, _vec, quaternion_ned
from swarm_emu.results.metrics import spreads

__all__ = ["view"]

WAIT_SLICE_S = 0.05
POLL_S = 0.01  # how often the samples that came are taken
SAMPLES_HELD = 1 << 16  # (forty vehicles' 50 Hz frames for half a minute)
SILENT_END_S = 10.0  # a run heard from that then sends nothing for this long has gone (killed outright)


def _ended(run: Path) -> bool:
    try:
        return '"run_end"' in (run / "events.jsonl").read_text(errors="replace")
    except OSError:
        return False


class _Live:
    """The newest state of each vehicle, and the channels it is served on."""

    def __init__(self, sc: Any, ids: list[int]) -> None:
        import foxglove

        def channel(topic: str, schema: str) -> Any:
            return foxglove.Channel(
                topic,
                message_encoding="json",
                schema=foxglove.Schema(name=schema, encoding="jsonschema", data=json.dumps(SCHEMAS[schema]).encode()),
            )

        self.sc, self.ids = sc, ids
        self.index = {v: j for j, v in enumerate(ids)}
        self.eta = np.full((len(ids), 6), np.nan)
        self.eta_dot = np.zeros((len(ids), 6))
        self.lock = threading.Lock()
        self.counts = {"frames": 0, "poses": 0, "scenes": 0}
        self.heard_at: float | None = None  # (monotonic) the newest state's arrival
        self.poses = {v: channel(f"/vehicle/{v}/pose", "foxglove.PoseInFrame") for v in ids}
        self.tf = channel("/tf", "foxglove.FrameTransforms")
        self.scene = channel("/scene", "foxglove.SceneUpdate")
        self.metrics = channel("/swarm/metrics", "swarm_emu.Metrics")

    def take(self, vid: int, eta: np.ndarray, eta_dot: np.ndarray) -> None:
        j = self.index.get(vid)
        if j is None:
            return
        with self.lock:
            self.eta[j], self.eta_dot[j] = eta, eta_dot
            self.counts["frames"] += 1
            self.heard_at = time.monotonic()
        ns = time.time_ns()
        q = quaternion_ned(eta[3:4], eta[4:5], eta[5:6])[0]
        self.poses[vid].log(
            {
                "timestamp": _stamp(ns),
                "frame_id": "ned",
                "pose": {"position": _vec(eta[:3]), "orientation": dict(zip("xyzw", map(float, q)))},
            },
            log_time=ns,
        )
        self.counts["poses"] += 1

    def tick(self) -> None:
        """/tf, /scene and /swarm/metrics from the newest states (the vehicles heard so far)."""
        with self.lock:
            have = ~np.isnan(self.eta[:, 0])
            eta, eta_dot = self.eta[have].copy(), self.eta_dot[have].copy()
        if not len(eta):
            return
        ids = [v for v, h in zip(self.ids, have) if h]
        H = self.sc.offsets[[v - 1 for v in ids]]
        ns = time.time_ns()
        stamp = _stamp(ns)
        q = quaternion_ned(eta[:, 3], eta[:, 4], eta[:, 5])
        self.tf.log(
            {
                "transforms": [
                    {
                        "timestamp": stamp,
                        "parent_frame_id": "world",
                        "child_frame_id": "ned",
                        "translation": _vec((0, 0, 0)),
                        "rotation": _WORLD_TO_NED,
                    }
                ]
                + [
                    {
                        "timestamp": stamp,
                        "parent_frame_id": "ned",
                        "child_frame_id": f"vehicle_{v}",
                        "translation": _vec(p),
                        "rotation": dict(zip("xyzw", map(float, r))),
                    }
                    for v, p, r in zip(ids, eta[:, :3], q)
                ]
            },
            log_time=ns,
        )
        self.scene.log(_scene(self.sc, stamp, ids, eta, H, None), log_time=ns)
        fe, vs, at = spreads(eta[None], eta_dot[None], H)
        self.metrics.log(
            {
                "timestamp": stamp,
                "formation_error_m": float(fe[0]),
                "velocity_spread_mps": float(vs[0]),
                "attitude_spread_rad": float(at[0]),
            },
            log_time=ns,
        )
        self.counts["scenes"] += 1


def view(
    run: str | Path,
    *,
    host: str = "127.0.0.1",
    port: int = 8765,
    wait_s: float = 60.0,
    duration_s: float | None = None,
    on_ready=None,
) -> dict[str, Any]:
    """Serve the run in folder ``run`` live until it ends; returns what was served.  ``on_ready(port)`` is
    called once the server listens (``port`` 0: a free one)."""
    try:
        import foxglove
    except ImportError:
        raise InputError("swarm-emu view needs the Foxglove SDK: pip install 'swarm-emu[view]'") from None
    import zenoh

    from swarm_emu.results.mcapfile import SCENE_HZ
    from swarm_emu.scenario import load_scenario
    from swarm_emu.up.control import tool_config, wait_started
    from vehicle.codec import Decoder, Heard, states

    run = Path(run)
    if not (0 <= port <= 65535):
        raise InputError(f"--port {port}: valid: 0 (a free one) to 65535")
    ep, _ = wait_started(run, wait_s)
    sc = load_scenario(run / "scenario.yaml")  # (a bad one: the ScenarioError main() reports)
    name = ep["run"]
    live = _Live(sc, list(sc.ids))
    conf = tool_config(run, ep)
    stop = threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    try:
        server = foxglove.start_server(name=f"swarm-emu {name}", host=host, port=port, capabilities=[])
    except Exception as e:  # (the SDK raises its own error types: a port in use, a bad host)
        raise RunError(f"cannot serve on {host}:{port}: {e}") from None
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as e:
        server.stop()
        raise RunError(f"{run}: cannot reach the run's router ({e}); is it still running?") from None
    decoders: dict[str, Any] = {}

    def on_frames(sample) -> None:
        key = str(sample.key_expr).split("/")[2]  # (the vehicle: with link.cells its key is its cell's too)
        dec = decoders.setdefault(key, Decoder())
        heard = [h for h in dec.decode(sample.payload.to_bytes()) if isinstance(h, Heard)]
        if heard:
            eta, eta_dot = states(heard)
            for h, e, d in zip(heard, eta, eta_dot):
                live.take(h.sysid, e, d)

    def on_status(sample) -> None:
        try:
            st = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        try:  # (what a status says is taken only if it has the shape a vehicle's has)
            vid = int(st["id"])
            eta = np.asarray(st["eta"], float).reshape(6)
            eta_dot = np.asarray(st.get("eta_dot") or np.zeros(6), float).reshape(6)
        except (KeyError, TypeError, ValueError):
            return
        live.take(vid, eta, eta_dot)

    over_udp = (ep.get("mavlink") or {}).get("transport") == "mavlink"
    # polled, not called back: a callback holds Zenoh's thread (and the GIL) for each sample, and a swarm of
    # forty at 50 Hz then lost four frames in five on the way to a viewer competing for the CPUs
    take = on_status if over_udp else on_frames
    sub = session.declare_subscriber(  # (mavlink/**: the frames on their cells' keys too, with link.cells)
        f"swarm/{name}/*/{'status' if over_udp else 'mavlink/**'}", zenoh.handlers.FifoChannel(SAMPLES_HELD)
    )
    served_on = server.port
    if on_ready is not None:
        on_ready(served_on)
    t_end = None if duration_s is None else time.monotonic() + duration_s
    next_tick, next_look = time.monotonic(), 0.0
    try:
        while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
            now = time.monotonic()
            if now >= next_tick:
                live.tick()
                next_tick += 1.0 / SCENE_HZ
            if now >= next_look:
                next_look = now + 0.5
                if _ended(run) or (live.heard_at is not None and now - live.heard_at > SILENT_END_S):
                    break
            while (sample := sub.try_recv()) is not None:
                take(sample)
            stop.wait(max(0.0, min(next_tick, next_look, time.monotonic() + POLL_S) - time.monotonic()))
    finally:
        sub.undeclare()
        session.close()
        server.stop()
    return {"run": name, "port": served_on, **live.counts, "source": "status" if over_udp else "frames"}
