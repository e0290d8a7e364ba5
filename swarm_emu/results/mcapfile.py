"""``run.mcap``: a run as one MCAP file for Foxglove (docs/run-folder.md, "Seeing a run").

Written from what the run folder holds (so ``swarm-emu export RUN --mcap`` makes one for an old folder),
JSON-encoded with Foxglove's well-known schemas, every message on the run's own clock: in lockstep and
``sim`` the scenario clock from the tlogs' epoch (2026-01-01T00:00:00Z), in real time the wall clock.

    /vehicle/<id>/pose     foxglove.PoseInFrame     each trajectory sample (NED, frame ``ned``)
    /tf                    foxglove.FrameTransforms ``world`` (z up) -> ``ned`` -> ``vehicle_<id>``
    /scene                 foxglove.SceneUpdate     at SCENE_HZ: the vehicles, their targets H_i around the
                                                    virtual leader, the pairs in range as lines coloured by
                                                    the share delivered, and the range spheres
    /swarm/metrics         swarm_emu.Metrics        formation error, velocity and attitude spread
    /link/pairs            swarm_emu.LinkPairs      each second: per pair sent, delivered, share; drops by reason
    /events                foxglove.Log             events.jsonl (faults, parameter sets, refusals, ...)
    /vehicle/<id>/mavlink  (raw, no schema)         the MAVLink 2 frames of vehicle-<id>.tlog as sent
"""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np

from swarm_emu.results.mcapmerge import Frames, Messages, Source, merge_into
from swarm_emu.results.metrics import spreads
from vehicle.clock import LOCKSTEP_TLOG_EPOCH_UNIX_S as LOCKSTEP_EPOCH_UNIX_S

__all__ = ["write_mcap", "MCAP_FILE", "SCENE_HZ", "LOCKSTEP_EPOCH_UNIX_S", "quaternion_ned"]

MCAP_FILE = "run.mcap"
SCENE_HZ = 10.0  # the scene's rate (the poses have every sample)
LINK_WINDOW_S = 1.0  # the per-pair shares, over windows this long

_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_VEC = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_POSE = {"type": "object", "properties": {"position": _VEC, "orientation": _QUAT}}
_COLOR = {"type": "object", "properties": {k: {"type": "number"} for k in ("r", "g", "b", "a")}}
_TRANSFORM = {
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": _VEC,
        "rotation": _QUAT,
    },
}
_SPHERE = {"type": "object", "properties": {"pose": _POSE, "size": _VEC, "color": _COLOR}}
_LINE = {
    "type": "object",
    "properties": {
        "type": {"type": "integer"},
        "pose": _POSE,
        "thickness": {"type": "number"},
        "scale_invariant": {"type": "boolean"},
        "points": {"type": "array", "items": _VEC},
        "color": _COLOR,
        "colors": {"type": "array", "items": _COLOR},
        "indices": {"type": "array", "items": {"type": "integer"}},
    },
}
_ENTITY = {
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "id": {"type": "string"},
        "lifetime": _TIME,
        "frame_locked": {"type": "boolean"},
        "spheres": {"type": "array", "items": _SPHERE},
        "lines": {"type": "array", "items": _LINE},
    },
}
SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.PoseInFrame": {
        "type": "object",
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE},
    },
    "foxglove.FrameTransforms": {
        "type": "object",
        "properties": {"transforms": {"type": "array", "items": _TRANSFORM}},
    },
    "foxglove.SceneUpdate": {
        "type": "object",
        "properties": {"deletions": {"type": "array"}, "entities": {"type": "array", "items": _ENTITY}},
    },
    "foxglove.Log": {
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "level": {"type": "integer"},
            "message": {"type": "string"},
            "name": {"type": "string"},
            "file": {"type": "string"},
            "line": {"type": "integer"},
        },
    },
    "swarm_emu.Metrics": {
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "formation_error_m": {"type": "number"},
            "velocity_spread_mps": {"type": "number"},
            "attitude_spread_rad": {"type": "number"},
        },
    },
    "swarm_emu.LinkPairs": {
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "window_s": {"type": "number"},
            "pairs": {
                "type": "array",
                "items": {
                    "type": "object",
                    "properties": {
                        "src": {"type": "integer"},
                        "dst": {"type": "integer"},
                        "sent": {"type": "integer"},
                        "delivered": {"type": "integer"},
                        "share": {"type": "number"},
                    },
                },
            },
            "dropped": {"type": "object", "additionalProperties": {"type": "integer"}},
        },
    },
}
# world (z up, as Foxglove's 3D panel draws) -> ned: half a turn about (x + y) / sqrt(2) swaps x and y, flips z
_WORLD_TO_NED = {"x": math.sqrt(0.5), "y": math.sqrt(0.5), "z": 0.0, "w": 0.0}
_Message = tuple[int, str, "str | None", Any]  # (log time ns, topic, schema name or None for raw, message)
_LEVELS = {"error": 5, "warning": 4, "info": 2}
_WARN = ("fault", "reject", "refused", "lost", "died", "exited", "stalled", "interrupted", "killed", "unbalanced")


def quaternion_ned(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(K, 4) x, y, z, w of the body-to-NED rotation R_z(yaw) R_y(pitch) R_x(roll) (Fossen's zyx)."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.stack(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ],
        axis=-1,
    )


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _vec(p) -> dict[str, float]:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def _xyz(p: list[float]) -> dict[str, float]:
    """_vec of a list of Python floats (no conversion)."""
    return {"x": p[0], "y": p[1], "z": p[2]}


@functools.lru_cache(maxsize=4)
def _pairs_of(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Every pair i < j of n vehicles (a scene's candidates for a line; made once per n, not per scene)."""
    ia, ib = np.triu_indices(n, 1)
    ia.flags.writeable = ib.flags.writeable = False
    return ia, ib


def _events(path: Path) -> list[dict[str, Any]]:
    try:
        lines = (path / "events.jsonl").read_text(encoding="utf-8").splitlines()
    except OSError:
        return []
    out = []
    for line in lines:
        try:
            out.append(json.loads(line))
        except ValueError:  # (a torn last line of a killed run)
            continue
    return out


def _origin_ns(events: list[dict[str, Any]]) -> tuple[int, float | None]:
    """(the clock's time of run time 0 in ns, the events' wall_s of the run's start, if known)."""
    start = next((e for e in events if e.get("event") == "run_start"), None)
    wall0 = start.get("wall_s") if start else None
    if start is not None and start.get("start_wall") is not None:  # real time: the wall clock
        return int(round(float(start["start_wall"]) * 1e9)), wall0
    return LOCKSTEP_EPOCH_UNIX_S * 1_000_000_000, wall0


def _wall_scale(events: list[dict[str, Any]], wall0: float | None, real_time: bool, duration_s: float) -> float:
    """Run seconds a wall-clock second of the events stands for: 1 in real time; in lockstep and sim, whose
    clock is the scenario's, the run's duration over the wall time it took (run_start to run_end)."""
    end = next((e.get("wall_s") for e in reversed(events) if e.get("event") == "run_end"), None)
    if real_time or wall0 is None or not isinstance(end, (int, float)) or end <= wall0:
        return 1.0
    return duration_s / (float(end) - wall0)


def _event_t(e: dict[str, Any], h_s: float, wall0: float | None, scale: float = 1.0) -> float:
    """An event's run time: its own ``t`` or step ``k`` if it has one, else its wall-clock offset from the
    run's start (times ``scale``: on the scenario clock, approximate)."""
    if isinstance(e.get("t"), (int, float)):
        return float(e["t"])
    if isinstance(e.get("k"), int):
        return e["k"] * h_s
    if wall0 is not None and isinstance(e.get("wall_s"), (int, float)):
        return max(0.0, (float(e["wall_s"]) - wall0) * scale)
    return 0.0


def _share_color(share: float | None) -> dict[str, float]:
    if share is None:
        return {"r": 0.6, "g": 0.6, "b": 0.6, "a": 0.8}
    return {"r": float(1.0 - share), "g": float(share), "b": 0.1, "a": 0.9}


def _pair_windows(decisions: np.ndarray | None, t_end: float) -> list[dict[str, Any]]:
    """Per window of LINK_WINDOW_S: {pairs: [{src, dst, sent, delivered, share}], dropped: {reason: n}} (a list,
    so that Foxglove plots one pair as ``/link/pairs.pairs[:]{src==1}{dst==2}.share``)."""
    from link.model import REASONS

    if decisions is None or len(decisions) == 0:
        return []
    n_win = max(1, int(math.ceil(t_end / LINK_WINDOW_S)))
    w = np.clip((np.asarray(decisions["t_send_s"]) // LINK_WINDOW_S).astype(np.int64), 0, n_win - 1)
    src, dst = np.asarray(decisions["src"], np.int64), np.asarray(decisions["dst"], np.int64)
    reason = np.asarray(decisions["reason"], np.int64)
    ok = reason == REASONS.index("delivered")
    key = (w * 65536 + src) * 65536 + dst
    keys, inv = np.unique(key, return_inverse=True)
    sent, got = np.bincount(inv), np.bincount(inv, weights=ok)
    drops = np.zeros((n_win, len(REASONS)), np.int64)
    np.add.at(drops, (w, reason), 1)
    out: list[dict[str, Any]] = [{"pairs": [], "dropped": {}} for _ in range(n_win)]
    for k, s, g in zip(keys.tolist(), sent.tolist(), got.tolist()):
        win, rest = divmod(k, 65536 * 65536)
        a, b = divmod(rest, 65536)
        out[win]["pairs"].append({"src": a, "dst": b, "sent": int(s), "delivered": int(g), "share": round(g / s, 4)})
    for win in range(n_win):
        out[win]["dropped"] = {REASONS[r]: int(drops[win, r]) for r in range(1, len(REASONS)) if drops[win, r]}
    return out


class _Out:
    def __init__(self, writer) -> None:
        self.w = writer
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}

    def channel(self, topic: str, schema: str | None, **meta: str) -> int:
        if topic not in self.channels:
            if schema is None:
                sid, enc = 0, "mavlink2"
            else:
                if schema not in self.schemas:
                    self.schemas[schema] = self.w.register_schema(
                        schema, "jsonschema", json.dumps(SCHEMAS[schema]).encode()
                    )
                sid, enc = self.schemas[schema], "json"
            self.channels[topic] = self.w.register_channel(topic, enc, sid, metadata=dict(meta))
        return self.channels[topic]


def write_mcap(path: Path, sc: Any, t: np.ndarray, ids: list[int], eta: np.ndarray, eta_dot: np.ndarray) -> Path:
    """``path / run.mcap`` of a run: t (K,), eta / eta_dot (K, N, 6) of vehicles ``ids`` (as close_run has
    them), the scenario ``sc``, and the folder's events, link decisions and tlogs, merged in time order as
    they are written (``mcapmerge``: MERGE_WINDOW_NS of run time held at a time).  Written to a temporary
    name and renamed: a file named run.mcap is always whole."""
    from swarm_emu.results.linkstats import read_decisions
    from swarm_emu.results.mcapwriter import McapWriter

    path = Path(path)
    events = _events(path)
    origin, wall0 = _origin_ns(events)
    real_time = origin != LOCKSTEP_EPOCH_UNIX_S * 1_000_000_000
    scale = _wall_scale(events, wall0, real_time, float(t[-1]) if len(t) else 0.0)
    dec_path = path / "link_decisions.npy"
    windows = _pair_windows(read_decisions(dec_path) if dec_path.exists() else None, float(t[-1]) if len(t) else 0.0)
    streams: list[Iterable[_Message]] = [
        _samples(sc, origin, t, ids, eta, eta_dot, windows),
        (
            (
                origin + int(round((i + 1) * LINK_WINDOW_S * 1e9)),
                "/link/pairs",
                "swarm_emu.LinkPairs",
                {
                    "timestamp": _stamp(origin + int(round((i + 1) * LINK_WINDOW_S * 1e9))),
                    "window_s": LINK_WINDOW_S,
                    **w,
                },
            )
            for i, w in enumerate(windows)
        ),
        sorted(
            (_log(e, origin + int(round(_event_t(e, sc.h_s, wall0, scale) * 1e9))) for e in events), key=lambda m: m[0]
        ),
    ]
    part = path / (MCAP_FILE + ".part")
    with open(part, "wb") as f:
        w = McapWriter(f)  # (the mcap package's Writer's bytes, at a fraction of its cost: results.mcapwriter)
        w.start(profile="", library="swarm-emu")
        out = _Out(w)
        for name, kind in (
            ("/tf", "foxglove.FrameTransforms"),
            ("/scene", "foxglove.SceneUpdate"),
            ("/swarm/metrics", "swarm_emu.Metrics"),
            ("/link/pairs", "swarm_emu.LinkPairs"),
            ("/events", "foxglove.Log"),
        ):  # (every channel declared, even with no message:
            out.channel(name, kind)  # an ideal link has no decisions to share out)
        for vid in ids:
            out.channel(f"/vehicle/{vid}/pose", "foxglove.PoseInFrame")
            out.channel(f"/vehicle/{vid}/mavlink", None, format=f"MAVLink 2 frames of vehicle-{vid}.tlog")
        sources: list[Source] = [Messages(out.channel, s) for s in streams]
        sources += [Frames(path, vid, out.channel(f"/vehicle/{vid}/mavlink", None)) for vid in ids]
        merge_into(w, sources)
        w.finish()
    part.replace(path / MCAP_FILE)
    return path / MCAP_FILE


def _log(e: dict[str, Any], n_e: int) -> _Message:
    name = str(e.get("event", "event"))
    level = _LEVELS["warning"] if any(w in name for w in _WARN) else _LEVELS["info"]
    return (
        n_e,
        "/events",
        "foxglove.Log",
        {
            "timestamp": _stamp(n_e),
            "level": level,
            "name": name,
            "file": "events.jsonl",
            "line": 0,
            "message": json.dumps({k: v for k, v in e.items() if k != "event"}, default=str),
        },
    )


def _samples(
    sc: Any,
    origin: int,
    t: np.ndarray,
    ids: list[int],
    eta: np.ndarray,
    eta_dot: np.ndarray,
    windows: list[dict[str, Any]],
) -> Iterator[_Message]:
    """The poses, transforms, metrics and scenes, sample after sample."""
    if not len(t):
        return
    ns = origin + np.round(np.asarray(t, float) * 1e9).astype(np.int64)
    H = sc.offsets[[i - 1 for i in ids]]
    q = quaternion_ned(eta[..., 3], eta[..., 4], eta[..., 5])
    fe, vs, at = spreads(eta, eta_dot, H)
    yield (
        int(ns[0]),
        "/tf",
        "foxglove.FrameTransforms",
        {
            "transforms": [
                {
                    "timestamp": _stamp(int(ns[0])),
                    "parent_frame_id": "world",
                    "child_frame_id": "ned",
                    "translation": _vec((0, 0, 0)),
                    "rotation": _WORLD_TO_NED,
                }
            ]
        },
    )
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    every = max(1, int(round(1.0 / (SCENE_HZ * max(dt, 1e-9)))))
    # as Python floats at once (a float() per number per sample was most of this generator's time)
    pos_k, q_k, ns_k = eta[..., :3].tolist(), q.tolist(), ns.tolist()
    fe_k, vs_k, at_k = fe.tolist(), vs.tolist(), at.tolist()
    for k in range(len(t)):
        n_k = ns_k[k]
        stamp = _stamp(n_k)
        tfs = []
        for j, vid in enumerate(ids):
            (x, y, z), (qx, qy, qz, qw) = pos_k[k][j], q_k[k][j]
            pos, rot = {"x": x, "y": y, "z": z}, {"x": qx, "y": qy, "z": qz, "w": qw}
            yield (
                n_k,
                f"/vehicle/{vid}/pose",
                "foxglove.PoseInFrame",
                {"timestamp": stamp, "frame_id": "ned", "pose": {"position": pos, "orientation": rot}},
            )
            tfs.append(
                {
                    "timestamp": stamp,
                    "parent_frame_id": "ned",
                    "child_frame_id": f"vehicle_{vid}",
                    "translation": pos,
                    "rotation": rot,
                }
            )
        yield (n_k, "/tf", "foxglove.FrameTransforms", {"transforms": tfs})
        yield (
            n_k,
            "/swarm/metrics",
            "swarm_emu.Metrics",
            {
                "timestamp": stamp,
                "formation_error_m": fe_k[k],
                "velocity_spread_mps": vs_k[k],
                "attitude_spread_rad": at_k[k],
            },
        )
        if k % every == 0 or k == len(t) - 1:
            win = windows[min(len(windows) - 1, int(t[k] // LINK_WINDOW_S))] if windows else None
            yield (n_k, "/scene", "foxglove.SceneUpdate", _scene(sc, stamp, ids, eta[k], H, win))


def _scene(
    sc: Any, stamp: dict[str, int], ids: list[int], eta_k: np.ndarray, H: np.ndarray, win: dict[str, Any] | None
) -> dict[str, Any]:
    """One SceneUpdate: the vehicles, their targets (the mean virtual leader + H_i), the pairs in range."""
    p = eta_k[:, :3]
    leader = (p - H).mean(axis=0)
    p_l, targets = p.tolist(), (leader + H).tolist()  # (Python floats at once, not a float() per number)
    ident = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    range_m = float(sc.link_spec.default.range_m) if sc.link_spec.default.range_m is not None else None
    spheres = [
        {
            "pose": {"position": _xyz(x), "orientation": ident},
            "size": _vec((1.5, 1.5, 1.5)),
            "color": {"r": 0.1, "g": 0.4, "b": 0.9, "a": 1.0},
        }
        for x in p_l
    ]
    spheres += [
        {
            "pose": {"position": _xyz(x), "orientation": ident},
            "size": _vec((0.8, 0.8, 0.8)),
            "color": {"r": 1.0, "g": 0.6, "b": 0.0, "a": 0.5},
        }
        for x in targets
    ]
    if range_m is not None and math.isfinite(range_m):
        d = 2 * range_m
        spheres += [
            {
                "pose": {"position": _xyz(x), "orientation": ident},
                "size": _vec((d, d, d)),
                "color": {"r": 0.3, "g": 0.6, "b": 1.0, "a": 0.03},
            }
            for x in p_l
        ]
    points, colors = [], []
    pairs = {(x["src"], x["dst"]): x for x in (win or {}).get("pairs", [])}
    ia, ib = _pairs_of(len(ids))
    if range_m is not None:  # (the pairs in range, found at once: a thousand vehicles have half a million pairs)
        near = np.einsum("ij,ij->i", p[ia] - p[ib], p[ia] - p[ib]) <= range_m * range_m
        ia, ib = ia[near], ib[near]
    for a, b in zip(ia.tolist(), ib.tolist()):
        there, back = pairs.get((ids[a], ids[b])), pairs.get((ids[b], ids[a]))
        sent = sum(x["sent"] for x in (there, back) if x)
        share = sum(x["delivered"] for x in (there, back) if x) / sent if sent else None
        points += [_xyz(p_l[a]), _xyz(p_l[b])]
        colors += [_share_color(share)] * 2
    lines = (
        [
            {
                "type": 2,
                "pose": {"position": _vec((0, 0, 0)), "orientation": ident},
                "thickness": 0.15,
                "scale_invariant": False,
                "points": points,
                "color": _share_color(None),
                "colors": colors,
                "indices": [],
            }
        ]
        if points
        else []
    )
    return {
        "deletions": [],
        "entities": [
            {
                "timestamp": stamp,
                "frame_id": "ned",
                "id": "swarm",
                "lifetime": {"sec": 0, "nsec": 0},
                "frame_locked": False,
                "metadata": [{"key": "scenario", "value": str(sc.name)}],
                "spheres": spheres,
                "lines": lines,
                "arrows": [],
                "cubes": [],
                "cylinders": [],
                "triangles": [],
                "texts": [],
                "models": [],
            }
        ],
    }


def export_mcap(path: Path) -> Path:
    """``run.mcap`` of a run folder that has none (or an older one): its scenario.yaml and trajectory.csv."""
    from swarm_emu.results.runfolder import read_trajectory
    from swarm_emu.scenario import load_scenario

    path = Path(path)
    sc = load_scenario(path / "scenario.yaml")
    t, ids, eta, eta_dot = read_trajectory(path / "trajectory.csv", hold_gaps=True)
    return write_mcap(path, sc, t, [int(i) for i in ids], eta, eta_dot)


def draw_scene(mcap_path: Path, png: Path) -> list[float]:
    """The first and last /scene frames of a run.mcap drawn from the side (north across, depth down) into
    ``png``, as Foxglove's 3D panel shows them looking west: vehicles, their targets, the pairs in range
    coloured by the share delivered.  Returns each frame's largest distance of a vehicle from its target (m)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mcap.reader import make_reader

    with open(mcap_path, "rb") as f:
        scenes = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/scene"])]
    if not scenes:
        raise ValueError(f"{mcap_path}: no /scene messages")
    fig, axes = plt.subplots(1, 2, figsize=(10, 5))
    t0 = scenes[0]["entities"][0]["timestamp"]["sec"]
    errors = []
    for ax, scene, title in zip(axes, (scenes[0], scenes[-1]), ("first frame", "last frame")):
        ent = scene["entities"][0]
        n = sum(1 for s in ent["spheres"] if s["color"]["a"] == 1.0)
        p, h = (
            np.array([[s["pose"]["position"][a] for a in "xyz"] for s in ent["spheres"][i : i + n]]) for i in (0, n)
        )
        for line in ent["lines"]:
            pts = np.array([[q[a] for a in "xz"] for q in line["points"]])
            for k in range(0, len(pts), 2):
                c = line["colors"][k] if line["colors"] else line["color"]
                ax.plot(pts[k : k + 2, 0], pts[k : k + 2, 1], color=(c["r"], c["g"], c["b"]), lw=0.8, alpha=0.7)
        ax.scatter(h[:, 0], h[:, 2], s=80, facecolors="none", edgecolors="tab:orange", label="target (leader + H_i)")
        ax.scatter(p[:, 0], p[:, 2], s=30, color="tab:blue", zorder=3, label="vehicle")
        errors.append(float(np.linalg.norm(p - h, axis=1).max()))
        stamp = ent["timestamp"]
        ax.set_title(
            f"{title}, t = {(stamp['sec'] - t0) + stamp['nsec'] * 1e-9:.1f} s: max |p - target| {errors[-1]:.2f} m",
            fontsize=9,
        )
        ax.set_xlabel("north (m)")
        ax.set_ylabel("depth (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.invert_yaxis()
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="best")
    fig.suptitle(
        f"{Path(mcap_path).parent.name}: /scene from the side (links in range, coloured by the share delivered)"
    )
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)
    return errors
