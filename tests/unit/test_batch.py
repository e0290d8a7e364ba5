"""A batch of seeds (sim.engine.simulate_batch) equals each seed run alone, bit for bit, and a campaign's
chunk of such points gives the rows its points give one at a time."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from swarm_emu.campaign.load import load_campaign
from swarm_emu.campaign.point import run_point, run_points
from swarm_emu.scenario import load_scenario, with_overrides
from swarm_emu.sim.engine import batchable, simulate, simulate_batch
from swarm_emu.sim.runner import sim_summaries, sim_summary

ROOT = Path(__file__).resolve().parents[2]


def _seeds(path: str, seeds, **keys):
    sc = load_scenario(ROOT / "scenarios" / path)
    return [with_overrides(sc, "the test", seed=s, **keys) for s in seeds]


def _same(a, b) -> None:
    for name in ("t", "eta", "eta_dot", "edges", "components"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape and x.dtype == y.dtype, name
        assert np.array_equal(x, y), name  # bit for bit: no tolerance
    assert a.link == b.link
    assert a.accounting == b.accounting
    assert a.connectivity() == b.connectivity()


@pytest.mark.parametrize(
    "path,keys",
    [
        ("seven.yaml", {"duration_s": 6.0}),
        ("line-five.yaml", {"duration_s": 6.0}),  # a range that cuts edges: components and books vary per seed
        ("seven-speed-limit.yaml", {"duration_s": 4.0}),
        ("circle-twenty.yaml", {"duration_s": 2.0}),
    ],
)
def test_a_batch_of_seeds_equals_each_seed_run_alone_bit_for_bit(path, keys):
    scs = _seeds(path, [3, 0, 11, 7, 5], **keys)
    batch = simulate_batch(scs)
    assert len(batch) == len(scs)
    for sc, got in zip(scs, batch):
        _same(simulate(sc), got)
    # the seeds really differ: the batch did not hand one swarm's trajectory to all
    assert not np.array_equal(batch[0].eta, batch[1].eta)


def test_a_batch_of_gains_and_seeds_equals_each_run_alone_bit_for_bit():
    base = _seeds("seven.yaml", [4], duration_s=6.0)[0]
    scs = [
        with_overrides(base, "the test", seed=s, control={"a": a, "b": b, "chi_x": x, "chi_v": v})
        for s, (a, b, x, v) in enumerate(
            [(1.0, 1.0, 0.3, 0.3), (2.5, 0.5, 0.3, 0.3), (1.0, 1.0, 0.7, 0.2), (0.2, 3.0, 0.9, 0.9)]
        )
    ]
    batch = simulate_batch(scs)
    for sc, got in zip(scs, batch):
        _same(simulate(sc), got)
    same_seed = [with_overrides(sc, "the test", seed=4) for sc in scs[:2]]  # only the gains differ
    a, b = simulate_batch(same_seed)
    assert np.array_equal(a.eta[0], b.eta[0]) and not np.array_equal(a.eta[-1], b.eta[-1])


def test_a_batch_cut_at_a_range_counts_each_swarms_edges_and_components_alone():
    scs = _seeds("line-five.yaml", range(6), duration_s=20.0, **{"link": {"range_m": 12.0}})
    batch = simulate_batch(scs)
    alone = [simulate(sc) for sc in scs]
    assert any(r.components.max() > 1 for r in alone)  # the range does cut the graph somewhere
    for a, b in zip(alone, batch):
        _same(a, b)


def test_a_batch_of_one_is_the_run_and_the_summaries_are_sim_summary_but_the_wall_time():
    scs = _seeds("seven.yaml", [1, 2], duration_s=5.0)
    _same(simulate(scs[0]), simulate_batch(scs[:1])[0])
    for sc, got in zip(scs, sim_summaries(scs)):
        want = sim_summary(sc)
        assert got.pop("wall_time_s") > 0 and want.pop("wall_time_s") > 0
        assert got == want


def test_a_batch_refuses_scenarios_that_differ_in_more_than_the_seed_or_need_the_node_path():
    a, b = _seeds("seven.yaml", [1, 2], duration_s=5.0)
    longer = with_overrides(b, "the test", duration_s=6.0)
    with pytest.raises(ValueError, match="may differ only in their seed and gains"):
        simulate_batch([a, longer])
    lossy = load_scenario(ROOT / "scenarios" / "seven-lossy-ramp.yaml")
    assert not batchable(lossy)
    with pytest.raises(ValueError, match="cannot run in a batch"):
        simulate_batch([lossy, lossy])
    assert simulate_batch([]) == []


def _tasks(
    tmp_path: Path, scenario: str, seeds: int, batch: bool = True, extra: str = "", duration_s: float = 4
) -> list[dict]:
    camp = tmp_path / "c.yaml"
    camp.write_text(
        f"name: b\nscenario: {(ROOT / 'scenarios' / scenario).as_posix()}\nseeds: {seeds}\n"
        f"set: {{duration_s: {duration_s}}}\nbatch: {str(batch).lower()}\n{extra}",
        encoding="utf-8",
    )
    plan = load_campaign(camp)
    return [
        {
            "index": p.index,
            "key": p.key,
            "mode": "sim",
            "scenario": p.scenario,
            "keep": "summary",
            "batch": plan.campaign.batch,
            "folder": str(tmp_path / p.key),
        }
        for p in plan.points
    ]


def _rows(results: list[dict]) -> list[dict]:
    out = []
    for r in results:
        r = dict(r, summary=dict(r["summary"]) if r["summary"] else None)
        for k in ("wall_time_s", "worker"):
            assert k in r
            r.pop(k)
        if r["summary"]:
            r["summary"].pop("wall_time_s")
        out.append(r)
    return out


def test_a_chunk_of_seeds_gives_the_rows_of_its_points_one_at_a_time(tmp_path, monkeypatch):
    import swarm_emu.sim.runner as runner

    batches: list[int] = []

    def spy(scs):
        batches.append(len(scs))
        return simulate_batch(scs)

    monkeypatch.setattr(runner, "simulate_batch", spy)
    tasks = _tasks(tmp_path, "seven.yaml", 4)
    batched = run_points(tasks)
    assert batches == [4]  # one batch ran them (not four points after a silent fallback)
    assert [r["key"] for r in batched] == [t["key"] for t in tasks]
    assert all(r["status"] == "ok" for r in batched)
    assert _rows(batched) == _rows([run_point(t) for t in tasks])
    assert len({r["summary"]["final_formation_error_m"] for r in batched}) == 4  # four seeds, four runs


def test_a_chunk_that_cannot_batch_runs_each_point_alone_with_its_own_row(tmp_path, monkeypatch):
    lossy = _tasks(tmp_path, "seven-lossy-ramp.yaml", 2, duration_s=1)  # the node path: never batched
    assert _rows(run_points(lossy)) == _rows([run_point(t) for t in lossy])
    # a seed whose initial draw fails fails its own row, in a batch or alone
    boxed = _tasks(tmp_path, "seven.yaml", 3, extra="axes: {vehicles.initial.box_m: [[[0, 0, 0], [5000, 5000, 0]]]}\n")
    rows = run_points(boxed)
    assert [r["status"] for r in rows] == ["error"] * 3
    assert all("never gave a connected graph" in r["error"] for r in rows)
    # an axis over the gains batches too, with the same rows as alone
    import swarm_emu.sim.runner as runner

    batches: list[int] = []
    monkeypatch.setattr(runner, "simulate_batch", lambda scs: batches.append(len(scs)) or simulate_batch(scs))
    gains = _tasks(tmp_path, "seven.yaml", 2, extra="axes: {control.a: [0.5, 2.0]}\n")
    assert len({t["scenario"]["control"]["a"] for t in gains}) == 2
    assert _rows(run_points(gains)) == _rows([run_point(t) for t in gains])
    assert batches == [4]  # two gains times two seeds: one batch
    monkeypatch.undo()
    # batch: false runs each alone: the same rows
    solo = _tasks(tmp_path, "seven.yaml", 3, batch=False)
    assert _rows(run_points(solo)) == _rows(run_points(_tasks(tmp_path, "seven.yaml", 3)))
