"""A campaign file in, its points out, every one of them held to the scenario's rules before anything runs.

    load_campaign(path)   -> Plan: the campaign, its scenario, the axes' values, and every Point

A point is the scenario file with the campaign's ``set`` and one value of each axis written into it (at the
key paths a scenario error names: ``link.loss.p``, ``faults[0].until_s``, ``vehicles.count``) and one seed,
then parsed as the file would be.  An axis path the scenario does not have, or a value its key refuses, is
one ScenarioError naming the campaign file, ``axes.<path>``, the value and the scenario's own reason.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from swarm_emu.campaign.spec import DEFAULT_METRICS, MAX_POINTS, UP_METRICS, Campaign, Linspace, Range
from swarm_emu.errors import ScenarioError, fmt_path
from swarm_emu.scenario import parse_scenario, scenario_to_dict
from swarm_emu.scenario.load import translate
from swarm_emu.scenario.yamlsrc import Source, load_yaml

__all__ = ["load_campaign", "Plan", "Point", "parse_key_path", "set_at", "point_key", "scenario_path"]

_KEY_PATH = re.compile(r"^[A-Za-z_][A-Za-z0-9_-]*(?:\.[A-Za-z_][A-Za-z0-9_-]*|\[\d+\])*$")
_STEP = re.compile(r"\.?([A-Za-z_][A-Za-z0-9_-]*)|\[(\d+)\]")
_UP_DEFAULTS = {"mavlink.gcs": "none"}  # an up-mode point sends no telemetry to 14550 unless the campaign sets it
CAMPAIGN_KEY = "{campaign_key}"  # a value that stands for the campaign's own signing key (made on first use)


def campaign_key_file(name: str) -> Path:
    """The signing key of campaign ``name``, made (32 random bytes, mode 600) the first time it is asked for:
    $XDG_CACHE_HOME/swarm-emu/campaign-keys/<name>.key (default ~/.cache/...), so a campaign that compares
    signed with unsigned runs needs no key by hand, and every point of it signs with the same key."""
    import os

    from swarm_emu.scenario.keyfile import write_key

    root = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "swarm-emu" / "campaign-keys"
    root.mkdir(parents=True, exist_ok=True, mode=0o700)
    p = root / f"{name}.key"
    if not p.exists():
        try:
            write_key(p)
        except FileExistsError:  # (made meanwhile by another sweep of the same campaign)
            pass
    return p


def _with_key(v: Any, name: str) -> Any:
    return str(campaign_key_file(name)) if v == CAMPAIGN_KEY else v


@dataclass(frozen=True)
class Point:
    """One run of a campaign: its axes' values, its seed, the resolved scenario, and its key (the hash of
    the resolved scenario and the mode: the name of its folder and its identity on --resume)."""

    index: int
    values: dict[str, Any]
    seed: int
    scenario: dict[str, Any]
    key: str


@dataclass
class Plan:
    """A campaign ready to run."""

    campaign: Campaign
    file: str
    scenario_file: Path
    axes: dict[str, list[Any]]  # each axis's values as the grid takes them (for a sample: the draws' range)
    points: list[Point]
    metrics: list[str]
    fault_names: list[str] = field(default_factory=list)

    @property
    def mode(self) -> str:
        return self.campaign.mode


def parse_key_path(text: str) -> tuple | None:
    """``"faults[0].until_s"`` -> ``("faults", 0, "until_s")``; None if it is not a key path."""
    if not isinstance(text, str) or not _KEY_PATH.match(text):
        return None
    return tuple(m.group(1) if m.group(1) is not None else int(m.group(2)) for m in _STEP.finditer(text))


def _path(name: str) -> tuple:
    """The key path of an axis or ``set`` name, which the campaign's spec has checked is one."""
    path = parse_key_path(name)
    if path is None:
        raise ValueError(f"{name!r} is not a key path")
    return path


def set_at(data: dict, path: tuple, value: Any) -> str | None:
    """Write ``value`` at ``path`` in plain data, making the mappings on the way; the reason it cannot be
    written (an index past a list's end, a key under a value that is not a mapping), or None."""
    node: Any = data
    for i, p in enumerate(path):
        last = i == len(path) - 1
        where = fmt_path(path[:i]) if i else "the top level"
        if isinstance(p, int):
            if not isinstance(node, list):
                return f"{where} is not a list"
            if p >= len(node):
                return f"{where} has {len(node)} entries (indices 0..{len(node) - 1})" if node else f"{where} is empty"
            if last:
                node[p] = value
            else:
                node = node[p]
        else:
            if not isinstance(node, dict):
                return f"{where} is not a mapping"
            if last:
                node[p] = value
            else:
                node = node.setdefault(p, {} if isinstance(path[i + 1], str) else [])
    return None


def point_key(mode: str, scenario: dict[str, Any]) -> str:
    """The identity of a point: 16 hex digits of the SHA-256 of its mode and resolved scenario."""
    text = json.dumps({"mode": mode, "scenario": scenario}, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _axis_values(src: Source, name: str, raw: Any) -> tuple[list[Any], Any]:
    """(the grid's values, the form: list, Range or Linspace) of one axis."""
    at = ("axes", name)
    if isinstance(raw, list):
        if not raw:
            raise src.bad(
                at, raw, "has no values; give a list of one or more, {from, to, step} or {linspace: [a, b, n]}"
            )
        return list(raw), raw
    form: Any = Linspace if "linspace" in raw else Range
    try:
        r = msgspec.convert(raw, form)
    except msgspec.ValidationError as e:
        raise translate(
            src, {"axes": {name: raw}}, str(e).replace("- at `$", f"- at `$.axes.{name}"), root=_AxesRoot
        ) from None
    if isinstance(r, Linspace):
        a, b, n = r.linspace
        return [float(x) for x in np.linspace(a, b, n)], r
    if r.to < r.from_:
        raise src.bad(at + ("to",), r.to, f"is below from ({r.from_:g}): a range goes up")
    n = int(math.floor((r.to - r.from_) / r.step + 0.5)) + 1
    if n > MAX_POINTS:
        raise src.bad(at + ("step",), r.step, f"makes {n:,} values; at most {MAX_POINTS:,}")
    integral = all(float(x).is_integer() for x in (r.from_, r.to, r.step))
    vals = [r.from_ + k * r.step for k in range(n)]
    vals = [v for v in vals if v <= r.to + r.step / 2]
    return ([int(round(v)) for v in vals] if integral else [round(v, 12) for v in vals]), r


class _AxesRoot(msgspec.Struct):  # the declared types an axis error is translated against
    axes: dict[str, Range]


def _latin_hypercube(forms: dict[str, Any], grids: dict[str, list], n: int, seed: int) -> list[dict[str, Any]]:
    """``n`` points, each axis's range cut in n strata and each stratum used once (in a random order per
    axis): a Linspace axis is drawn uniform in [a, b], a list or a range picks one of its values."""
    rng = np.random.default_rng(seed)
    cols = {}
    for name, form in forms.items():
        u = (rng.permutation(n) + rng.random(n)) / n
        if isinstance(form, Linspace):
            a, b, _ = form.linspace
            cols[name] = [float(a + (b - a) * x) for x in u]
        else:
            vals = grids[name]
            cols[name] = [vals[min(int(x * len(vals)), len(vals) - 1)] for x in u]
    return [{name: cols[name][k] for name in forms} for k in range(n)]


def scenario_path(campaign_file: str | Path, given: str) -> Path | None:
    """The scenario a campaign names: relative to the campaign file, or else, for a path through a
    ``scenarios/`` folder (``../scenarios/faults/x.yaml``), the shipped scenario of that name (so a shipped
    campaign runs from an install, or copied elsewhere); None if neither is a file."""
    p = Path(campaign_file).parent / given
    if p.is_file():
        return p
    parts = Path(given).parts
    if "scenarios" in parts:
        from swarm_emu.scenario import shipped

        q = shipped(Path(*parts[len(parts) - parts[::-1].index("scenarios") :]).as_posix())
        if q.is_file():
            return q
    return None


def _smoke(camp: Campaign) -> Campaign:
    """The campaign on a reduced grid: each axis at its first and last value, the first seed, at most 4
    samples (to try a campaign before paying for it)."""
    axes: dict[str, Any] = {}
    for name, raw in camp.axes.items():
        if isinstance(raw, list):
            axes[name] = [raw[0], raw[-1]] if len(raw) > 1 else list(raw)
        elif "linspace" in raw and isinstance(raw["linspace"], list) and len(raw["linspace"]) == 3:
            axes[name] = {"linspace": [raw["linspace"][0], raw["linspace"][1], min(2, raw["linspace"][2])]}
        elif {"from", "to"} <= set(raw):
            axes[name] = [raw["from"], raw["to"]] if raw["to"] != raw["from"] else [raw["from"]]
        else:
            axes[name] = raw
    seeds = 1 if isinstance(camp.seeds, int) else camp.seeds[:1]
    sample = msgspec.structs.replace(camp.sample, n=min(camp.sample.n, 4)) if camp.sample else None
    return msgspec.structs.replace(camp, axes=axes, seeds=seeds, sample=sample)


def load_campaign(path: str | Path, *, smoke: bool = False) -> Plan:
    """Read and check a campaign file and expand it to its points (``smoke``: on a reduced grid, see
    ``_smoke``); ScenarioError on any bad input."""
    value, lines = load_yaml(path)
    src = Source(str(path), lines)
    if not isinstance(value, dict):
        raise src.bad((), value, "a campaign must be a mapping of keys (name, scenario, axes, seeds, ...)")
    try:
        camp = msgspec.convert(value, Campaign)
    except msgspec.ValidationError as e:
        raise translate(src, value, str(e), root=Campaign) from None

    if smoke:
        camp = _smoke(camp)
    scn_path = scenario_path(path, camp.scenario)
    if scn_path is None:
        raise src.bad(
            ("scenario",),
            camp.scenario,
            f"is not a file ({Path(path).parent / camp.scenario} from the campaign's folder, nor a shipped scenario)",
        )
    base_raw, base_lines = load_yaml(scn_path)
    scn_src = Source(str(scn_path), base_lines)
    base = parse_scenario(copy.deepcopy(base_raw), scn_src)  # the scenario itself is sound (its own errors)
    if not isinstance(base_raw, dict):
        raise src.bad(("scenario",), camp.scenario, "is not a scenario mapping")

    up = camp.mode != "sim"
    fixed: dict[str, Any] = dict(_UP_DEFAULTS) if up else {}
    fixed.update(camp.set)
    if up:
        fixed["clock"] = camp.mode
    for name, v in camp.set.items():
        if parse_key_path(name) is None:
            raise src.bad(("set", name), name, "is not a scenario key path", valid="e.g. link.loss.p, faults[0].at_s")
        if name in ("clock",) and up and v != camp.mode:
            raise src.bad(("set", name), v, f"is the campaign's mode to say (mode: {camp.mode})")
    data0 = copy.deepcopy(base_raw)
    for name, v in fixed.items():
        why = set_at(data0, _path(name), _with_key(copy.deepcopy(v), camp.name))
        if why:
            where = ("set", name) if name in camp.set else ("mode",)
            raise src.bad(where, v, f"cannot be written into {camp.scenario}: {why}")

    grids: dict[str, list] = {}
    forms: dict[str, Any] = {}
    for name, raw in camp.axes.items():
        if parse_key_path(name) is None:
            raise src.bad(
                ("axes", name),
                name,
                "is not a scenario key path",
                valid="dotted keys and [index], e.g. link.loss.p, faults[0].duration_s, vehicles.count",
            )
        if name == "seed":
            raise src.bad(("axes", name), name, "is the campaign's seeds: key to say (seeds: 5 or a list)")
        if name in fixed:
            raise src.bad(("axes", name), name, "is also in set: (or fixed by the mode); give it in one place")
        grids[name], forms[name] = _axis_values(src, name, raw)
    first = {n: vs[0] for n, vs in grids.items()}
    memo: dict[str, dict] = {}  # (the seed changes no rule: a combination is parsed once, its seed set after)
    for name, vals in grids.items():  # each value with the other axes at their first: a refused value names its axis
        for k, v in enumerate(vals):
            # (past its first value, only this axis differs from a point that parsed: it is to blame, whatever
            # key the scenario's rule names, e.g. vehicles.count against formation.shape)
            _parse_point(
                src,
                camp,
                scn_src,
                data0,
                {**first, name: v},
                base.seed,
                ("axes", name, k) if isinstance(camp.axes[name], list) else ("axes", name),
                blame=name,
                sure=k > 0,
                memo=memo,
            )

    seeds = list(range(base.seed, base.seed + camp.seeds)) if isinstance(camp.seeds, int) else list(camp.seeds)
    if len(set(seeds)) != len(seeds):
        raise src.bad(("seeds",), seeds, "lists a seed twice: each would be the same run")
    names = list(grids)
    if camp.sample is not None:
        if not names:
            raise src.bad(("sample",), "...", "draws points inside the axes: give axes to draw from")
        combos = _latin_hypercube(forms, grids, camp.sample.n, camp.sample.seed)
    elif camp.zip:
        lens = {n: len(grids[n]) for n in names}
        if len(set(lens.values())) > 1:
            lead = names[0]
            odd = next(n for n in names if lens[n] != lens[lead])
            raise src.bad(
                ("axes", odd),
                f"{lens[odd]} values",
                f"must have as many values as {lead} ({lens[lead]}) with zip: true",
            )
        combos = [dict(zip(names, vs)) for vs in zip(*(grids[n] for n in names))] if names else [{}]
    else:
        total = math.prod(len(grids[n]) for n in names) * len(seeds)
        if total > MAX_POINTS:
            raise src.bad(
                ("axes",), f"{total:,} points", f"is more than {MAX_POINTS:,}; sample: {{n: ...}} draws fewer"
            )
        combos = [dict(zip(names, vs)) for vs in itertools.product(*(grids[n] for n in names))]
    if len(combos) * len(seeds) > MAX_POINTS:
        raise src.bad(("sample", "n"), len(combos), f"times {len(seeds)} seeds is more than {MAX_POINTS:,} points")

    points: list[Point] = []
    seen: dict[str, int] = {}
    for combo in combos:
        once = _parse_point(src, camp, scn_src, data0, combo, seeds[0], ("axes",), memo=memo)
        for seed in seeds:
            resolved = {**once, "seed": seed}
            key = point_key(camp.mode, resolved)
            if key in seen and camp.sample is None:
                raise src.bad(
                    ("axes",),
                    combo,
                    f"gives the same run as point {seen[key]}: two axis values that the scenario resolves alike",
                )
            seen.setdefault(key, len(points))
            points.append(Point(len(points), dict(combo), seed, resolved, key))
    from swarm_emu.results.faults import fault_name

    fault_names = [fault_name(f, i) for i, f in enumerate(base.faults)]
    metrics = _metrics(src, camp, fault_names)
    return Plan(camp, str(path), scn_path, grids, points, metrics, fault_names)


def _parse_point(
    src: Source,
    camp: Campaign,
    scn_src: Source,
    data0: dict,
    combo: dict[str, Any],
    seed: int,
    at: tuple,
    blame: str | None = None,
    sure: bool = False,
    memo: dict | None = None,
) -> dict[str, Any]:
    """The resolved scenario of one point (the campaign's error, at ``at`` or the axis it names, if refused);
    ``memo`` keeps each combination's, so the grid's checks and its expansion parse it once."""
    key = repr(sorted(combo.items()))
    if memo is not None and key in memo:
        return {**memo[key], "seed": seed}
    out = _parse_point_once(src, camp, scn_src, data0, combo, seed, at, blame, sure)
    if memo is not None:
        memo[key] = out
    return out


def _parse_point_once(
    src: Source,
    camp: Campaign,
    scn_src: Source,
    data0: dict,
    combo: dict[str, Any],
    seed: int,
    at: tuple,
    blame: str | None,
    sure: bool,
) -> dict[str, Any]:
    from swarm_emu.scenario.faultspec import check_runnable

    data = copy.deepcopy(data0)
    for name, v in combo.items():
        why = set_at(data, _path(name), _with_key(copy.deepcopy(v), camp.name))
        if why:
            raise src.bad(("axes", name), name, f"is not in {camp.scenario}: {why}")
    data["seed"] = seed
    try:
        sc = parse_scenario(data, scn_src)
        check_runnable(sc, "sim" if camp.mode == "sim" else "up")
    except ScenarioError as e:
        spath = fmt_path(e.path) if e.path else ""
        axis = (
            blame
            if blame is not None and (sure or _touches(spath, blame))
            else next(
                (
                    n
                    for n in combo
                    if spath == n
                    or spath.startswith(n + ".")
                    or spath.startswith(n + "[")
                    or n.startswith(spath + ".")
                    or n.startswith(spath + "[")
                ),
                None,
            )
        )
        given = next((n for n in camp.set if spath.startswith(n) or n.startswith(spath)), None)
        if axis is not None:
            where, val = (at if at[:2] == ("axes", axis) else ("axes", axis)), combo[axis]
        elif given is not None:
            where, val = ("set", given), camp.set[given]
        elif "type" in e.path and "faults" in e.path:
            where, val = ("mode",), camp.mode
        else:
            where, val = ("scenario",), camp.scenario
        reason = (
            e.message
            + (f"; valid: {e.valid}" if e.valid else "")
            + (f" (did you mean {e.suggestion!r}?)" if e.suggestion else "")
        )
        raise src.bad(where, val, f"{camp.scenario}: {spath or 'the scenario'}: {reason}") from None
    return scenario_to_dict(sc)


def _touches(spath: str, name: str) -> bool:
    return spath == name or spath.startswith((name + ".", name + "[")) or name.startswith((spath + ".", spath + "["))


def _metrics(src: Source, camp: Campaign, faults: list[str]) -> list[str]:
    """The campaign's metric names, faults.* expanded to each fault's recovery and peak error."""
    if camp.metrics is not None:
        names = list(camp.metrics)
    else:
        names = list(DEFAULT_METRICS) + (list(UP_METRICS) if camp.mode != "sim" else [])
    out: list[str] = []
    for k, m in enumerate(names):
        if m == "faults.*":
            for f in faults:
                out += [f"faults.{f}.recovery_s", f"faults.{f}.formation_error_m_peak_during"]
            continue
        if not re.match(r"^[A-Za-z_][A-Za-z0-9_.-]*$", m):
            raise src.bad(
                ("metrics", k),
                m,
                "is not a summary field name",
                valid="e.g. convergence_time_s, link_accounting.totals.delivered, faults.<name>.recovery_s",
            )
        if m.startswith("faults.") and not any(m.startswith(f"faults.{f}.") for f in faults):
            raise src.bad(
                ("metrics", k),
                m,
                "names a fault the scenario does not have",
                valid=", ".join(faults) or "(the scenario has no faults)",
            )
        out.append(m)
    if "passed" not in out:
        out.append("passed")
    return out
