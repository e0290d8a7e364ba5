"""Scenario files in and out: YAML -> ``Scenario`` with errors that say where, and back.

    load_scenario(path)     read strictly (``yamlsrc``), convert (``spec``), check what joins sections
    parse_scenario(value)   the same from plain data (the child's configuration, tests)
    scenario_to_dict(sc)    the resolved form: every default that applies filled in, None left out;
                            parse_scenario(scenario_to_dict(sc)) == sc
    with_overrides(sc, ..)  command-line overrides, held to the same bounds as the file's keys
    json_schema()           the JSON Schema of a scenario file (``swarm-emu schema``)

Every error is one ``ScenarioError``: file, line, key path, the bad value, what is valid and the
nearest valid key.  msgspec says what is wrong and where (``- at `$.link.pairs[0]```); this module
turns that into our form, looking the valid keys and choices up in the declaration.
"""

from __future__ import annotations

import enum
import math
import re
import typing
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import yaml
from msgspec.structs import force_setattr

from swarm_emu.errors import ScenarioError, nearest
from swarm_emu.scenario import spec
from swarm_emu.scenario.keyfile import read_key
from swarm_emu.scenario.linkspec import core_params, pair_delay
from swarm_emu.scenario.members import check_members, check_placement
from swarm_emu.scenario.spec import Scenario
from swarm_emu.scenario.yamlsrc import Source, load_yaml
from vehicle import params
from vehicle.formation import offsets

__all__ = [
    "load_scenario",
    "parse_scenario",
    "scenario_to_dict",
    "scenario_yaml",
    "with_overrides",
    "json_schema",
    "check",
    "translate",
    "parse_path",
    "resolved_yaml",
]

_AT = re.compile(r"^(?P<msg>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", re.S)
_STEP = re.compile(r"\.([A-Za-z_][A-Za-z0-9_-]*)|\[(\d+)\]")
_RULE = re.compile(r"^([a-z_]+): (.*)$", re.S)  # "key: message", as spec's section rules raise them
_INF_OK = {"range_m"}  # keys where .inf means unlimited
_PATTERN_HELP = {spec.NAME_RE.pattern: "1-64 characters of A-Z a-z 0-9 _ -"}
for _t, _help in (
    (
        spec.KeyUnderRun,
        f"one of {spec.GRANTABLE} (ID a vehicle id); the clock, control, requests and status are never granted",
    ),
    (spec.Ipv4, "an IPv4 address, e.g. 127.0.0.1"),
    (spec.UdpEndpoint, "udpout:HOST:PORT with an IPv4 HOST (e.g. udpout:127.0.0.1:14550), or none"),
    (spec.Via, "HOST:PORT with an IPv4 HOST, e.g. 127.0.0.1:14700"),
):
    _pattern = typing.get_args(_t)[1].pattern
    _PATTERN_HELP[_pattern] = _PATTERN_HELP[_pattern.replace("\\", "\\\\")] = _help  # (msgspec doubles backslashes)


def load_scenario(path: str | Path) -> Scenario:
    """Read, validate and resolve a scenario file; ScenarioError on any bad input."""
    value, lines = load_yaml(path)
    return parse_scenario(value, Source(str(path), lines))


def parse_scenario(value: Any, src: Source | None = None) -> Scenario:
    """A Scenario from plain data (as YAML gives it); ScenarioError naming the key on bad input."""
    src = src or Source("<memory>")
    if not isinstance(value, dict):
        raise src.bad((), value, "a scenario must be a mapping of keys (name, duration_s, vehicles, ...)")
    _finite(src, (), value)
    try:
        sc = msgspec.convert(value, Scenario)
    except msgspec.ValidationError as e:
        raise translate(src, value, str(e)) from None
    sc.__dict__["source"] = src.file
    check(sc, src)
    return sc


def _finite(src: Source, path: tuple, v: Any) -> None:
    """NaN anywhere, and inf but where it means unlimited, are errors (msgspec passes them unbounded)."""
    if isinstance(v, dict):
        for k, x in v.items():
            _finite(src, path + (k,), x)
    elif isinstance(v, list):
        for i, x in enumerate(v):
            _finite(src, path + (i,), x)
    elif isinstance(v, float) and not math.isfinite(v):
        if math.isnan(v) or not (path and path[-1] in _INF_OK and v > 0):
            raise src.bad(
                path,
                v,
                "must be a finite number" + ("" if not path or path[-1] not in _INF_OK else " or .inf (unlimited)"),
            )


def parse_path(text: str | None) -> tuple:
    if not text:
        return ()
    return tuple(m.group(1) if m.group(1) is not None else int(m.group(2)) for m in _STEP.finditer(text))


def _value_at(value: Any, path: tuple) -> tuple[bool, Any]:
    for p in path:
        try:
            value = value[p]
        except (KeyError, IndexError, TypeError):
            return False, None
    return True, value


def _strip(t: Any) -> Any:
    while typing.get_origin(t) is typing.Annotated:
        t = typing.get_args(t)[0]
    return t


def _options(t: Any) -> list:
    t = _strip(t)
    return [_strip(a) for a in typing.get_args(t)] if typing.get_origin(t) is typing.Union else [t]


def _type_at(root: Any, value: Any, path: tuple) -> Any:
    """The declared type at ``path`` (a Struct class, a list type, a Literal...), the union member
    picked by what the data holds; None if it cannot be told."""
    t, v = root, value
    for p in path:
        t = _pick(t, v)
        if t is None:
            return None
        if isinstance(p, int):
            args = typing.get_args(t)
            if not args:
                return None
            t = args[0] if typing.get_origin(t) is list else args[min(p, len(args) - 1)]
        else:
            hints = typing.get_type_hints(t, include_extras=True) if isinstance(t, type) else {}
            if p not in hints:
                return None
            t = hints[p]
        _, v = _value_at(v, (p,))
    return _pick(t, v)


def _pick(t: Any, v: Any) -> Any:
    """The member of a union that a value is meant to be (by tag, mapping or list)."""
    opts = [o for o in _options(t) if o is not type(None)]
    structs = [o for o in opts if isinstance(o, type) and issubclass(o, msgspec.Struct)]
    if isinstance(v, dict) and structs:
        tagged = [o for o in structs if o.__struct_config__.tag is not None]
        if tagged:
            for o in tagged:
                if v.get(o.__struct_config__.tag_field) == o.__struct_config__.tag:
                    return o
            return typing.Union[tuple(tagged)]
        return structs[0]
    if isinstance(v, list):
        lists = [o for o in opts if typing.get_origin(o) in (list, tuple)]
        if lists:
            return lists[0]
    return opts[0] if len(opts) == 1 else t


def _is_struct(t: Any) -> bool:
    return isinstance(t, type) and issubclass(t, msgspec.Struct)


def _fields(t: Any) -> list[str]:
    return list(t.__struct_fields__) if _is_struct(t) else []


def _choices(t: Any) -> list[str]:
    out = []
    for o in _options(t):
        if typing.get_origin(o) is typing.Literal:
            out += [str(a) for a in typing.get_args(o)]
        elif isinstance(o, type) and issubclass(o, enum.Enum):
            out += [str(m.value) for m in o]
        elif isinstance(o, type) and issubclass(o, msgspec.Struct) and o.__struct_config__.tag is not None:
            out.append(str(o.__struct_config__.tag))
    return out


def _kind(v: Any) -> str:
    return {
        bool: "a boolean",
        int: "an integer",
        float: "a number",
        str: "a string",
        list: "a list",
        dict: "a mapping",
        type(None): "empty (null)",
    }.get(type(v), type(v).__name__)


_EXPECTED_NAMES = {
    "float": "a number",
    "int": "an integer",
    "str": "a string",
    "bool": "true or false",
    "array": "a list",
    "object": "a mapping",
    "null": "empty (null)",
}


def translate(src: Source, value: Any, text: str, root: Any = Scenario) -> ScenarioError:
    """msgspec's error ``text`` on ``value`` (declared by ``root``) as a ScenarioError in our form."""
    m = _AT.match(text)
    if m is None:  # (every msgspec validation error names its path)
        raise ValueError(f"not a msgspec validation error: {text!r}")
    msg, path = m.group("msg"), parse_path(m.group("path"))
    has, bad = _value_at(value, path)
    t = _type_at(root, value, path)

    if (u := _RULE.match(msg)) and u.group(1) in _fields(t):  # a section's own rule, broken at one key
        return _at_key(src, value, path + (u.group(1),), u.group(2))
    if u := re.match(r"Object contains unknown field `(.+)`", msg):
        key = u.group(1)
        valid = _fields(t)
        cfg = t.__struct_config__ if _is_struct(t) else None
        what = f"unknown key {key!r}" + (f" for {path[-1]} {cfg.tag_field} {cfg.tag!r}" if cfg and cfg.tag else "")
        return src.error(path + (key,), what, valid=", ".join(valid) or None, suggestion=nearest(key, valid))
    if u := re.match(r"Object missing required field `(.+)`", msg):
        key = u.group(1)
        where = ".".join(map(str, path)) or "the top level"
        tag = t.__struct_config__.tag if _is_struct(t) else None
        return src.error(path + (key,), f"is required (missing under {where}" + (f", by {tag!r})" if tag else ")"))
    if msg.startswith("Invalid enum value") or msg.startswith("Invalid value"):
        parent = _type_at(root, value, path[:-1]) if path else None
        choices = _choices(t) or _choices(parent)
        return src.bad(
            path,
            bad,
            "is not a known choice",
            valid=", ".join(choices) or None,
            suggestion=nearest(bad, choices) if isinstance(bad, str) else None,
        )
    if u := re.match(r"Expected `str` matching regex '(.+)'", msg):
        return src.bad(path, bad, "is not valid", valid=_PATTERN_HELP.get(u.group(1), f"matching {u.group(1)}"))
    if u := re.match(r"Expected `(\w+)` ([<>]=?) (\S+)$", msg):
        bound = float(u.group(3))
        return src.bad(path, bad, f"is out of range: must be {u.group(2)} {bound:g}")
    if u := re.match(r"Expected `array` of length (\d+), got (\d+)", msg):
        return src.bad(path, bad, f"must be a list of {u.group(1)} numbers, not {u.group(2)}")
    if u := re.match(r"Expected `(.+?)`, got `(\w+)`", msg):
        want = " or ".join(_EXPECTED_NAMES.get(w.strip(), w.strip()) for w in u.group(1).split("|"))
        shown = _fields(t)
        extra = f" with keys {', '.join(shown)}" if shown and "object" in u.group(1) else ""
        return src.bad(path, bad, f"must be {want}{extra}, not {_kind(bad)}")
    return src.bad(path, bad, msg) if has else src.error(path, msg)


def _at_key(src: Source, value: Any, path: tuple, message: str) -> ScenarioError:
    has, bad = _value_at(value, path)
    return src.bad(path, bad, message) if has else src.error(path, message)


def check(sc: Scenario, src: Source) -> None:
    """The rules that join sections (each error at the key that breaks it)."""
    n, rate = sc.count, sc.rate_hz
    if sc.duration_s * rate < 1:
        raise src.bad(("duration_s",), sc.duration_s, f"is shorter than one step at rate_hz {rate:g}")
    ini = sc.vehicles.initial
    if isinstance(ini, list) and len(ini) != n:
        raise src.bad(("vehicles", "initial"), f"{len(ini)} states", f"must list exactly vehicles.count = {n} states")
    f = sc.formation
    if f.offsets_m is not None and len(f.offsets_m) != n:
        raise src.bad(
            ("formation", "offsets_m"),
            f"{len(f.offsets_m)} offsets",
            f"must be a list of vehicles.count = {n} [x, y, z] offsets (m)",
        )
    if f.shape is not None:
        try:
            offsets(f.shape, n, f.unit_m)
        except ValueError as e:
            raise src.bad(("formation", "shape"), f.shape, str(e)) from None
    if not f.allow_shared_offsets and n > 1:
        H = np.round(sc.offsets, 9)  # (to a nanometre: a float's last bits are no second slot)
        order = np.lexsort(H.T[::-1])
        same = np.flatnonzero((H[order][1:] == H[order][:-1]).all(axis=1))
        if len(same):
            i, j = sorted((int(order[same[0]]), int(order[same[0] + 1])))
            at = ("formation", "offsets_m", j) if f.offsets_m is not None else ("formation",)
            raise src.bad(
                at,
                sc.offsets[j].tolist(),
                f"vehicles {i + 1} and {j + 1} have the same offset: they would "
                "aim for one point; set formation.allow_shared_offsets: true if that is the experiment",
            )
    link = sc.link
    if link.tx_rate_hz is not None and link.tx_rate_hz > rate:
        raise src.bad(
            ("link", "tx_rate_hz"),
            link.tx_rate_hz,
            f"must be <= rate_hz ({rate:g}): a vehicle sends at most once a step",
        )
    if sc.record.rate_hz is not None and sc.record.rate_hz > rate:
        raise src.bad(("record", "rate_hz"), sc.record.rate_hz, f"is out of range: must be <= rate_hz ({rate:g})")
    _check_faults(sc, src)
    _check_params(src, sc, ("link",), lambda: core_params(link))
    _check_mavlink(sc, src)
    for i, p in enumerate(sc.parameters):
        if p.vehicle > n:
            raise src.bad(("parameters", i, "vehicle"), p.vehicle, "is not a vehicle id", valid=f"1..{n}")
        why = params.check(p.name, p.value)
        if why is not None:
            raise src.bad(
                ("parameters", i, "name" if "parameter" in why or "read only" in why else "value"),
                p.name if "parameter" in why or "read only" in why else p.value,
                why,
            )
    for i, pair in enumerate(link.pairs):
        at = ("link", "pairs", i)
        for key in ("src", "dst"):
            ids = getattr(pair, key)
            for j, v in enumerate([ids] if isinstance(ids, int) else ids if isinstance(ids, list) else []):
                if v > n:
                    raise src.bad(
                        at + (key,) + ((j,) if isinstance(ids, list) else ()),
                        v,
                        "is not a vehicle id",
                        valid=f"1..{n}, a list of them, or '*'",
                    )
        if pair.delay is not None:
            try:
                pair_delay(link.delay, pair)
            except msgspec.ValidationError as e:
                raise _rule(src, sc, at + ("delay",), _msg_of(e)) from None
        _check_params(src, sc, at, lambda pair=pair: core_params(link, pair))


def _msg_of(e: msgspec.ValidationError) -> str:
    """msgspec's reason, without the path it names."""
    m = _AT.match(str(e))
    return m.group("msg") if m is not None else str(e)


def _check_faults(sc: Scenario, src: Source) -> None:
    """Every id a fault names is a vehicle; a partition's groups are disjoint; a thruster fault has a limit
    to cut."""
    n = sc.count
    f: Any
    for i, f in enumerate(sc.faults):  # (each kind's own fields, looked at by kind)
        for key in ("vehicles", "src", "dst", "to"):
            for j, v in enumerate(getattr(f, key, None) or []):
                if v > n:
                    raise src.bad(("faults", i, key, j), v, "is not a vehicle id", valid=f"1..{n}")
        if f.__struct_config__.tag == "partition":
            seen: set[int] = set()
            for g, group in enumerate(f.groups):
                for j, v in enumerate(group):
                    if v > n:
                        raise src.bad(("faults", i, "groups", g, j), v, "is not a vehicle id", valid=f"1..{n}")
                    if v in seen:
                        raise src.bad(("faults", i, "groups", g, j), v, "is in two groups: groups are disjoint")
                    seen.add(v)
        if f.__struct_config__.tag == "thruster" and f.fraction > 0 and sc.limits.max_accel_mps2 is None:
            raise src.bad(
                ("faults", i, "fraction"),
                f.fraction,
                "cuts limits.max_accel_mps2, which is not set (unlimited): set it, e.g. limits: {max_accel_mps2: 1.0}",
            )


def _check_mavlink(sc: Scenario, src: Source) -> None:
    """The port plan fits, ``via`` has a transport to carry, the signing key file is there and sound
    (its path made absolute, from the scenario's folder, so a vehicle process finds it too)."""
    m, n = sc.mavlink, sc.count
    if m.base_port is not None and m.base_port + n > 65535:
        raise src.bad(
            ("mavlink", "base_port"),
            m.base_port,
            f"leaves no room for {n} vehicles (base_port + id must be a port <= 65535)",
        )
    if m.via is not None and sc.transport != "mavlink":
        raise src.bad(("mavlink", "via"), m.via, "applies only with transport: mavlink (frames over UDP)")
    ext = sc.link.external
    if ext is not None:
        if ext.zenoh and ext.truth_to is not None:
            raise src.bad(
                ("link", "external", "truth_to"),
                ext.truth_to,
                "is the UDP form's: with zenoh: true the "
                "truth feed is on swarm/<run>/<id>/truth (subscribe to swarm/<run>/*/truth)",
            )
        if ext.zenoh and sc.transport != "zenoh":
            raise src.bad(
                ("link", "external", "zenoh"),
                True,
                "hands the frames to a stack on Zenoh keys: it needs transport: zenoh (or --transport zenoh)",
            )
        if not ext.zenoh and sc.transport != "mavlink":
            raise src.bad(
                ("link", "external"),
                "...",
                "hands the frames to a stack over UDP: it needs transport: mavlink (or --transport mavlink)",
            )
        if sc.clock != "realtime":
            raise src.bad(
                ("link", "external"),
                "...",
                "needs clock: realtime (in lockstep a vehicle waits for "
                "every neighbour's frame, and a stack may drop it)",
            )
        if m.via is not None:
            raise src.bad(
                ("mavlink", "via"),
                m.via,
                "is link.external's to say with a stack in the loop: give link.external.send_to instead",
            )
    _check_swarm_link(sc, src)
    _check_cells(sc, src)
    check_members(sc, src)
    check_placement(sc, src)
    key_file = sc.signing.key_file
    if key_file is not None:
        base = Path(src.file).parent if src.file and Path(src.file).is_file() else Path.cwd()
        path = (base / key_file).resolve()
        try:
            read_key(path)
        except ValueError as e:
            raise src.bad(("signing", "key_file"), key_file, str(e)) from None
        force_setattr(sc, "signing", msgspec.structs.replace(sc.signing, key_file=str(path)))


def _check_cells(sc: Scenario, src: Source) -> None:
    """Range-limited delivery: a margin no vehicle outruns in a step, and a transport that cuts by cell."""
    cells = sc.link.cells
    if cells is None:
        return
    at = ("link", "cells", "margin_m")
    v = sc.limits.max_speed_mps
    if v is not None and cells.margin_m < v / sc.rate_hz:
        raise src.bad(
            at,
            cells.margin_m,
            f"is less than a vehicle moves in a step at limits.max_speed_mps {v:g} and rate_hz {sc.rate_hz:g}",
            valid=f">= {v / sc.rate_hz:.3g} m",
        )
    if sc.mavlink.via is not None:
        raise src.bad(("link", "cells"), "...", "cannot cut what a router (mavlink.via) forwards: leave out one")
    if sc.mavlink.swarm_link is not None:
        raise src.bad(("link", "cells"), "...", "cannot cut a byte stream (mavlink.swarm_link): leave out one")


def _check_swarm_link(sc: Scenario, src: Source) -> None:
    """Every vehicle's stream endpoint fills in and parses, no two share one, and the rest of the scenario
    can run over streams (frames over MAVLink, in real time); a stack on the far end says so."""
    from swarm_emu.scenario.swarmlink import endpoint_of

    sl, ext, at = sc.mavlink.swarm_link, sc.link.external, ("mavlink", "swarm_link")
    if sl is None:
        if ext is not None and ext.swarm_link:
            raise src.bad(
                ("link", "external", "swarm_link"),
                True,
                "says the stack is on the far end of each vehicle's swarm link, but mavlink.swarm_link is not set",
                valid="mavlink: {swarm_link: {endpoint: 'serial:{radio}/{id}:57600'}}",
            )
        return
    if sc.transport != "mavlink":
        raise src.bad(
            ("transport",),
            str(sc.transport),
            "carries no frame over mavlink.swarm_link: it needs transport: mavlink (or --transport mavlink)",
        )
    if sc.clock != "realtime":
        raise src.bad(
            at,
            "...",
            "needs clock: realtime (a line paced to its capacity drops frames; in lockstep a "
            "vehicle waits for every neighbour's)",
        )
    if sc.mavlink.via is not None:
        raise src.bad(
            ("mavlink", "via"),
            sc.mavlink.via,
            "is the UDP swarm link's router: with mavlink.swarm_link "
            "the far end of each vehicle's stream carries its frames",
        )
    if ext is not None and not ext.swarm_link:
        raise src.bad(
            ("link", "external"),
            "...",
            "with mavlink.swarm_link the stack is on the far end of each "
            "vehicle's stream: give link.external: {swarm_link: true} (and truth_to, if it takes one)",
        )
    for name in sl.endpoints:
        if not (name.isdigit() and 1 <= int(name) <= sc.count):
            raise src.bad(
                at + ("endpoints", name),
                sl.endpoints[name],
                f"is under {name!r}, not a vehicle id",
                valid=f"1..{sc.count}",
            )
    seen: dict[str, int] = {}
    for vid in sc.ids:
        where = at + (("endpoints", str(vid)) if str(vid) in sl.endpoints else ("endpoint",))
        try:
            ep = endpoint_of(sc, vid)
        except ValueError as e:
            raise src.bad(where, sl.template(vid), f"vehicle {vid}: {e}") from None
        own = ep.serial()[0] if ep.kind == "serial" else f"{ep.kind}:{ep.host}:{ep.port}"
        if own in seen:
            raise src.bad(
                where,
                sl.template(vid),
                f"gives vehicle {vid} the endpoint of vehicle {seen[own]} ({own}): "
                "each vehicle needs its own (use {id} or {N+id})",
            )
        seen[own] = vid


def _rule(src: Source, sc: Scenario, at: tuple, message: str) -> ScenarioError:
    """An error from a rule ("key: message" points at that key)."""
    u = _RULE.match(message)
    if u:
        return _at_key(src, msgspec.to_builtins(sc), at + (u.group(1),), u.group(2))
    return src.error(at, message)


def _check_params(src: Source, sc: Scenario, at: tuple, build) -> None:
    try:
        build()
    except ValueError as e:
        raise _rule(src, sc, at, str(e)) from None


def _prune(v: Any) -> Any:
    """None values left out, tuples as lists (the plain data YAML and JSON give)."""
    if isinstance(v, dict):
        return {k: _prune(x) for k, x in v.items() if x is not None}
    if isinstance(v, (list, tuple)):
        return [_prune(x) for x in v]
    return v


def scenario_to_dict(sc: Scenario) -> dict[str, Any]:
    """The scenario with every default that applies filled in, in the YAML layout (None values, keys
    that are off, left out); parse_scenario(it) == sc."""
    return _prune(msgspec.to_builtins(sc))


def scenario_yaml(sc: Scenario) -> str:
    """The resolved form as YAML text (scenario.yaml in a run folder, ``validate --resolved``); libyaml's
    emitter where installed (the same representers, so the same text: 1.3 ms against 7.4 ms for seven.yaml,
    paid by every point of a campaign)."""
    return resolved_yaml(scenario_to_dict(sc))


def resolved_yaml(data: dict[str, Any]) -> str:
    """YAML text of a resolved scenario's plain data (scenario_to_dict's), as scenario_yaml writes it."""
    dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)
    return yaml.dump(data, Dumper=dumper, sort_keys=False, default_flow_style=None, width=100)


def with_overrides(sc: Scenario, where: str = "the command line", **keys: Any) -> Scenario:
    """``sc`` with top-level keys replaced (seed, duration_s, clock...), validated as if the file had
    said so; an error names the override (``where``, e.g. "--duration-s") instead of the file."""
    if not keys:
        return sc
    data = scenario_to_dict(sc) | {k: (v.value if isinstance(v, enum.Enum) else v) for k, v in keys.items()}
    out = parse_scenario(data, Source(where if len(keys) == 1 else "the command line"))
    out.__dict__["source"] = sc.source  # later errors (the initial draw, say) still name the file
    return out


def json_schema() -> dict[str, Any]:
    """The JSON Schema of a scenario file, for editors (``swarm-emu schema``)."""
    schema = msgspec.json.schema(Scenario)
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "swarm-emu scenario"
    return _fix_inf(schema)


def _fix_inf(v: Any) -> Any:
    """JSON has no inf: a default of inf (unlimited) is written as the string YAML reads back, ".inf"."""
    if isinstance(v, dict):
        return {k: _fix_inf(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_fix_inf(x) for x in v]
    if isinstance(v, float) and math.isinf(v):
        return ".inf"
    return v
