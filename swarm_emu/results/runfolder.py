"""The run folder, a contract that users and tests read (docs/architecture.md section 5).

    runs/<UTC timestamp>-<scenario>/   (or --out DIR)
        scenario.yaml     the resolved scenario: rerunning it reproduces the run
        trajectory.csv    t,id,x,y,z,roll,pitch,yaw,vx,vy,vz,droll,dpitch,dyaw (s, NED m, rad, m/s, rad/s)
        summary.json      metrics, expectations, passed
        events.jsonl      one JSON object a line, flushed as written
        formation_3d.png, consensus_x.png, consensus_vx.png

Writers flush as they go, so an interrupted run keeps what it recorded.
"""

from __future__ import annotations

import json
import math
import shutil
import time
from pathlib import Path
from typing import Any, Iterable

import msgspec
import numpy as np

from swarm_emu.errors import InputError
from swarm_emu.files import FileRefused, read_bounded
from swarm_emu.scenario import Scenario, scenario_yaml

__all__ = [
    "RunFolder",
    "prepare_run_dir",
    "scenario_folders",
    "MARKER",
    "FOLDER_MODE",
    "TRAJECTORY_HEADER",
    "read_trajectory",
    "trajectory_lines",
    "default_run_dir",
    "merge_vehicle_files",
    "merge_vehicle_records",
    "TRAJECTORY_RECORD_FLOATS",
    "tlog_index",
    "MAX_RECORD_BYTES",
]

TRAJECTORY_HEADER = "t,id,x,y,z,roll,pitch,yaw,vx,vy,vz,droll,dpitch,dyaw"


def default_run_dir(name: str, root: str | Path = "runs") -> Path:
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    base = Path(root) / f"{stamp}-{name}"
    out, k = base, 1
    while out.exists():
        k += 1
        out = Path(f"{base}-{k}")
    return out


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return f if math.isfinite(f) else (None if math.isnan(f) else ("inf" if f > 0 else "-inf"))
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    return v


_encode_json = msgspec.json.Encoder().encode


def trajectory_lines(t: list[float], ids: list[int], values: np.ndarray) -> str:
    """trajectory.csv's lines (without its header): t[i], ids[i], then the 12 numbers of values[i] (eta,
    eta_dot).  Each number in the shortest digits that read back to it exactly, as repr has them, written
    as JSON writes them (``1e-05`` as ``0.00001``, ``1e+16`` as ``1e16``): msgspec writes the digits ~10x as
    fast as repr, the lines ~4x, which had been most of a vehicle's record-keeping.  Not finite (which JSON cannot hold):
    repr's digits, ``nan`` and ``inf`` as Python reads them."""
    v = np.asarray(values, dtype=np.float64)
    if not len(ids):
        return ""
    rows = v.tolist()
    if not (np.isfinite(v).all() and all(math.isfinite(x) for x in t)):
        return "".join(f"{tk!r},{i},{','.join(map(repr, r))}\n" for tk, i, r in zip(t, ids, rows))
    for r, tk, i in zip(rows, t, ids):
        r[0:0] = (float(tk), int(i))
    text = _encode_json(rows).decode()
    return text[2:-2].replace("],[", "\n") + "\n"


MARKER = ".swarm-emu-run"  # written in every run folder when it is made: --force replaces only a folder holding it
FOLDER_MODE = 0o700  # a run folder's mode: its tlogs and endpoints.json are for the user who ran it


def _protected(p: Path, protect: Iterable[Path]) -> str | None:
    """Why ``p`` must never be replaced: the current folder or one above it, the home folder or one above it,
    or a folder that holds (or is) one of ``protect`` (the scenario's); None if it may be."""
    here, home = Path.cwd().resolve(), Path.home().resolve()
    if p == here or here.is_relative_to(p):
        return "is the current folder or holds it"
    if p == home or home.is_relative_to(p):
        return "is the home folder or holds it"
    for q in protect:
        q = Path(q).resolve()
        if q == p or q.is_relative_to(p):
            return f"holds {q} (the scenario's folder)"
    return None


def scenario_folders(sc: Scenario) -> list[Path]:
    """The folders a run must never replace for ``sc``: the scenario file's, and its signing key's."""
    out = [Path(sc.source).parent] if sc.source != "<memory>" else []
    if sc.signing.key_file:
        out.append(Path(sc.signing.key_file).parent)
    return out


def prepare_run_dir(
    path: str | Path, *, force: bool = False, protect: Iterable[Path] = (), mode: int = FOLDER_MODE
) -> Path:
    """The run folder, made new (``mode``, 0700 by default) with its MARKER: an existing non-empty folder is
    refused (a previous run is never overwritten nor appended to) unless ``force``, which replaces it whole,
    and only if a run made it (it holds MARKER) and it is none of the folders ``_protected`` names.  A
    symbolic link, a file or an unwritable place is one InputError naming it."""
    p = Path(path)
    if p.is_symlink():
        raise InputError(
            f"--out {p}: is a symbolic link; give the folder itself (a run never follows a link it "
            "would write or replace)"
        )
    if p.exists() and not p.is_dir():
        raise InputError(f"--out {p}: is a file, not a folder; give a new folder for the run")
    if p.is_dir() and any(p.iterdir()):
        if not force:
            raise InputError(
                f"--out {p}: already holds a run (or other files); give a new folder, or --force to replace it whole"
            )
        why = _protected(p.resolve(), protect)
        if why is not None:
            raise InputError(f"--out {p}: {why}; --force never replaces it: give a folder of its own for the run")
        if not (p / MARKER).is_file() or (p / MARKER).is_symlink():
            raise InputError(
                f"--out {p}: holds files that no run made (no {MARKER} in it); --force replaces only "
                "a run folder: give a new folder, or empty this one yourself"
            )
        shutil.rmtree(p)
    try:
        p.mkdir(parents=True, exist_ok=True, mode=mode)
        p.chmod(mode)  # (mkdir's mode is masked by the umask; a folder that was there empty keeps its own)
        (p / MARKER).write_text(json.dumps({"made_by": "swarm-emu", "at_unix_s": round(time.time(), 3)}) + "\n")
    except OSError as e:
        raise InputError(f"--out {p}: cannot be written ({e.strerror or e})") from None
    return p


class RunFolder:
    """A run folder being written, new (see ``prepare_run_dir``).  Use as a context manager; files close on exit."""

    def __init__(self, path: str | Path, *, force: bool = False, protect: Iterable[Path] = (), mode: int = FOLDER_MODE):
        self.path = prepare_run_dir(path, force=force, protect=protect, mode=mode)
        self._events = open(self.path / "events.jsonl", "w", encoding="utf-8", buffering=1)
        self._t0 = time.time()

    def __enter__(self) -> "RunFolder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if not self._events.closed:
            self._events.close()

    def event(self, kind: str, **fields: Any) -> None:
        rec = {"wall_s": round(time.time() - self._t0, 6), "event": kind, **fields}
        self._events.write(json.dumps(_jsonable(rec)) + "\n")

    def lines(self, text: str) -> None:
        """Append ready-made JSONL lines (link decisions) to events.jsonl."""
        if text:
            self._events.write(text)

    def write_scenario(self, sc: Scenario) -> None:
        """scenario.yaml: the resolved scenario (rerunning it reproduces the run)."""
        (self.path / "scenario.yaml").write_text(scenario_yaml(sc), encoding="utf-8")

    def write_json(self, name: str, data: dict[str, Any]) -> None:
        tmp = self.path / (name + ".tmp")
        tmp.write_text(json.dumps(_jsonable(data), indent=2) + "\n", encoding="utf-8")
        tmp.replace(self.path / name)

    def write_trajectory(self, t: np.ndarray, ids: list[int], eta: np.ndarray, eta_dot: np.ndarray) -> None:
        """t (K,), eta/eta_dot (K, N, 6), ids (N,)."""
        ids = [int(v) for v in ids]
        t = np.asarray(t, float)
        n, block = len(ids), max(1, 20_000 // max(1, len(ids)))  # (instants a write: ~20,000 lines held)
        with open(self.path / "trajectory.csv", "w", encoding="utf-8") as f:
            f.write(TRAJECTORY_HEADER + "\n")
            for a in range(0, len(t), block):
                e, v = np.asarray(eta[a : a + block], float), np.asarray(eta_dot[a : a + block], float)
                k = len(e)
                values = np.concatenate([e, v], axis=2).reshape(k * n, 12)
                f.write(trajectory_lines(np.repeat(t[a : a + k], n).tolist(), ids * k, values))


def merge_vehicle_files(files: list[Path], out: Path) -> int:
    """Merge per-vehicle CSVs (same header) into one long-format trajectory.csv sorted by (t, id).

    Lines are copied verbatim (full precision); a torn last line of a killed
    vehicle is dropped.  Returns the number of rows.
    """
    return len(_merge(files, out)[0])


# a row of vehicles/<id>.traj.bin: (t, eta (6), eta_dot (6)) as float64, this machine's byte order
TRAJECTORY_RECORD_FLOATS = 13


def merge_vehicle_records(
    files: list[Path], out: Path, ids: list[int] | None = None, hold_gaps: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """merge_vehicle_files, then read_trajectory of what it wrote (``ids``, ``hold_gaps`` as there),
    without parsing the text back: each vehicle's rows as numbers from ``<id>.traj.bin`` beside its CSV,
    the same rows in binary, where that file holds exactly the rows kept of the CSV (their times
    equal); else (a file missing, a kill between the two writes) every row from the merged lines.
    Parsing 13 decimal numbers a row was two thirds of the close of a lockstep seven."""
    rows, times = _merge(files, out)
    blocks = []
    for f, t_f in times.items():
        rec = None if t_f is None else _read_records(f.with_name(f"{f.stem}.traj.bin"))
        if rec is None or t_f is None or len(rec) != len(t_f) or not np.array_equal(rec[:, 0], t_f):
            lines = [r[2] for r in rows]
            data = np.loadtxt(lines, delimiter=",", ndmin=2) if lines else np.empty((0, TRAJECTORY_RECORD_FLOATS + 1))
            return _assemble(data, ids, hold_gaps)
        blocks.append(np.column_stack([rec[:, 0], np.full(len(rec), float(f.stem)), rec[:, 1:]]))
    data = np.concatenate(blocks) if blocks else np.empty((0, TRAJECTORY_RECORD_FLOATS + 1))
    # the merged file's order: by (t, id), stably (as the lines were sorted)
    return _assemble(data[np.lexsort((data[:, 1], data[:, 0]))], ids, hold_gaps)


def _merge(files: list[Path], out: Path) -> tuple[list[tuple[float, int, str]], dict[Path, list[float] | None]]:
    """The rows written to ``out`` (t, id, line) in its order, and per file read, the times of its rows
    kept: None for a file that is not one vehicle's own (its rows all of the vehicle its name gives)."""
    rows: list[tuple[float, int, str]] = []
    times: dict[Path, list[float] | None] = {}
    for f in files:
        if not f.exists():
            continue
        t_f: list[float] = []
        vids: set[int] = set()
        with open(f, encoding="utf-8") as fh:
            next(fh, None)
            for line in fh:
                if not line.endswith("\n") or line.count(",") != TRAJECTORY_HEADER.count(","):
                    continue
                t, vid, _ = line.split(",", 2)
                rows.append((float(t), int(vid), line))
                t_f.append(rows[-1][0])
                vids.add(rows[-1][1])
        times[f] = t_f if f.stem.isdigit() and vids <= {int(f.stem)} else None
    rows.sort(key=lambda r: (r[0], r[1]))
    with open(out, "w", encoding="utf-8") as fh:
        fh.write(TRAJECTORY_HEADER + "\n")
        fh.writelines(r[2] for r in rows)
    return rows, times


def _read_records(path: Path) -> np.ndarray | None:
    """A traj.bin's whole rows, (n, 13); None if it is not there or not a regular file, or past the bound
    on a record (files.read_bounded: no FIFO, device or link to one is read)."""
    try:
        data = read_bounded(path, MAX_RECORD_BYTES, "trajectory record")
    except (FileRefused, OSError):
        return None
    n = len(data) // (8 * TRAJECTORY_RECORD_FLOATS)
    return np.frombuffer(data, dtype=np.float64, count=n * TRAJECTORY_RECORD_FLOATS).reshape(
        n, TRAJECTORY_RECORD_FLOATS
    )


MAX_RECORD_BYTES = 8 * 1024**3  # a vehicle's tlog or receive record read back: days of 50 Hz at 40 vehicles


def tlog_index(data: bytes) -> Iterable[tuple[int, int, int]]:
    """(time stamp in us, start, length) of each MAVLink 2 frame of a tlog's bytes (an 8-byte big-endian
    stamp, then the frame, each); a torn or foreign tail ends the walk.  Offsets, not copies: the caller
    slices what it needs."""
    i, end = 0, len(data)
    while i + 8 + 12 <= end:
        j = i + 8
        if data[j] != 0xFD:
            return
        n = data[j + 1] + 12 + (13 if data[j + 2] & 1 else 0)
        if j + n > end:
            return
        yield int.from_bytes(data[i:j], "big"), j, n
        i = j + n


def read_trajectory(
    path: str | Path, ids: list[int] | None = None, hold_gaps: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(t (K,), ids (N,), eta (K, N, 6), eta_dot (K, N, 6)) from a trajectory.csv.

    ``ids`` selects vehicles (default all).  Only instants at which every
    selected vehicle has a row are kept (a vehicle that died stops having rows).
    ``hold_gaps``: a vehicle's missing rows between two it has (it was down: killed and
    started again, or frozen) are its last state held, velocity zero: where it stayed.
    """
    return _assemble(np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2), ids, hold_gaps)


def _assemble(
    data: np.ndarray, ids: list[int] | None, hold_gaps: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """read_trajectory's arrays from trajectory.csv's rows as numbers (t, id, then 12 values a row)."""
    if data.size == 0:
        return np.empty(0), np.array(ids or [], int), np.empty((0, len(ids or []), 6)), np.empty((0, len(ids or []), 6))
    if ids is not None:
        data = data[np.isin(data[:, 1].astype(int), ids)]
    found = np.unique(data[:, 1]).astype(int)
    times = np.unique(data[:, 0])
    n = len(found)
    idx = {v: i for i, v in enumerate(found)}
    eta = np.full((len(times), n, 6), np.nan)
    rate = np.full((len(times), n, 6), np.nan)
    tpos = np.searchsorted(times, data[:, 0])
    vpos = np.array([idx[int(v)] for v in data[:, 1]])
    eta[tpos, vpos] = data[:, 2:8]
    rate[tpos, vpos] = data[:, 8:14]
    if hold_gaps:
        for j in range(n):
            have = ~np.isnan(eta[:, j, 0])
            rows = np.flatnonzero(have)
            if rows.size < 2:
                continue
            gap = np.flatnonzero(~have[rows[0] : rows[-1] + 1]) + rows[0]
            if gap.size:
                last = np.maximum.accumulate(np.where(have, np.arange(len(times)), 0))[gap]
                eta[gap, j] = eta[last, j]
                rate[gap, j] = 0.0
    full = ~np.isnan(eta).any(axis=(1, 2))
    return times[full], found, eta[full], rate[full]
