"""The in-process simulator: the paper's case converges, determinism, limits, the run-folder contract."""

import json
import math

import numpy as np
import pytest

from swarm_emu.cli import main
from swarm_emu.results.runfolder import TRAJECTORY_HEADER, read_trajectory
from swarm_emu.scenario import load_scenario, with_overrides
from swarm_emu.sim import simulate
from tests.conftest import SCENARIOS

ALL = sorted(SCENARIOS.rglob("*.yaml"))  # every shipped scenario, those in faults/, attacks/ and stack/ too


@pytest.fixture(scope="module")
def seven():
    sc = load_scenario(SCENARIOS / "seven.yaml")
    return sc, simulate(sc)


def test_seven_forms_the_paper_v(seven):
    sc, r = seven
    p = r.eta[-1, :, :3]
    H = sc.offsets
    rel = p[:, None, :] - p[None, :, :]
    want = H[:, None, :] - H[None, :, :]
    assert np.abs(rel - want).max() < 5e-3  # relative positions = H_i - H_j, at the chatter floor
    v = r.eta_dot[-1, :, :3]
    assert np.abs(v - v.mean(axis=0)).max() < 0.1  # velocities agree (floor ~4e-2 m/s at h = 0.02 s)
    att = r.eta[-1, :, 3:]
    assert np.abs(att - att.mean(axis=0)).max() < math.radians(0.5)  # attitudes agree
    # and it really moved: the initial error was metres
    rel0 = r.eta[0, :, None, :3] - r.eta[0, None, :, :3]
    assert np.abs(rel0 - want).max() > 10


def test_same_seed_same_trajectory_other_seed_other(seven):
    sc, r = seven
    again = simulate(sc)
    assert np.array_equal(again.eta, r.eta) and np.array_equal(again.eta_dot, r.eta_dot)
    other = simulate(with_overrides(sc, seed=8), steps=10)
    assert not np.array_equal(other.eta[0], r.eta[0])


def test_speed_limited_case_respects_limits_and_still_converges():
    sc = load_scenario(SCENARIOS / "seven-speed-limit.yaml")
    r = simulate(sc)
    speed = np.linalg.norm(r.eta_dot[:, :, :3], axis=-1)
    assert speed.max() <= sc.limits.max_speed_mps + 1e-12
    assert np.abs(r.eta_dot[:, :, 3:]).max() <= math.radians(sc.limits.max_rate_dps) + 1e-12
    from swarm_emu.results.metrics import summarize

    s = summarize(sc, r.t, r.eta, r.eta_dot)
    fast = summarize(
        *(lambda s7: (s7, *(lambda x: (x.t, x.eta, x.eta_dot))(simulate(s7))))(load_scenario(SCENARIOS / "seven.yaml"))
    )
    assert s["converged"] and s["convergence_time_s"] > fast["convergence_time_s"]  # limits lengthen it (paper 1.5)


@pytest.mark.parametrize("path", ALL, ids=lambda p: p.relative_to(SCENARIOS).as_posix())
def test_every_scenario_runs_a_few_steps(path):
    from swarm_emu.errors import ScenarioError
    from swarm_emu.scenario.faultspec import check_runnable

    sc = load_scenario(path)
    if any(f.__struct_config__.tag in ("freeze", "kill", "restart", "spoof") for f in sc.faults):
        with pytest.raises(ScenarioError, match="run the scenario with `swarm-emu up`"):  # process faults: up only
            check_runnable(sc, "sim")
        return
    r = simulate(sc, steps=5)
    assert r.eta.shape == (6, sc.count, 6) and np.all(np.isfinite(r.eta))


def test_range_limited_topology_is_exact_at_large_n():
    """The Verlet list must give exactly the brute-force in-range graph, every step."""
    from swarm_emu.bench import lattice_scenario
    from swarm_emu.scenario.topology import Neighbours
    from vehicle.wire import wire_view

    sc = lattice_scenario(300)
    from swarm_emu.scenario import initial_states

    eta, eta_dot = initial_states(sc)
    nb = Neighbours(sc.link_spec, sc.ids, skin_m=1.0)
    rng = np.random.default_rng(0)
    for _ in range(40):
        eta_w, _ = wire_view(eta, eta_dot)
        recv, send = nb.edges(eta[:, :3], eta_w[:, :3])
        d = np.linalg.norm(eta_w[None, :, :3] - eta[:, None, :3], axis=-1)
        np.fill_diagonal(d, np.inf)
        br, bs = np.nonzero(d <= 30.0)
        assert np.array_equal(recv, br) and np.array_equal(send, bs)
        eta = eta.copy()
        eta[:, :3] += rng.normal(scale=0.2, size=(sc.count, 3))
    assert nb.rebuilds > 1


def test_sim_cli_writes_the_run_folder_contract(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["sim", str(SCENARIOS / "line-five.yaml"), "--out", str(out), "--quiet"])
    assert code == 0
    for name in (
        "scenario.yaml",
        "trajectory.csv",
        "summary.json",
        "events.jsonl",
        "formation_3d.png",
        "consensus_x.png",
        "consensus_vx.png",
    ):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert (out / "trajectory.csv").read_text().splitlines()[0].startswith("t,id,x,y,z,roll,pitch,yaw,vx,vy,vz")
    assert TRAJECTORY_HEADER.startswith("t,id,x,y,z,roll,pitch,yaw,vx,vy,vz")
    s = json.loads((out / "summary.json").read_text())
    for key in (
        "converged",
        "convergence_time_s",
        "final_formation_error_m",
        "chatter_floor",
        "min_separation_m",
        "connectivity",
        "expectations",
        "passed",
    ):
        assert key in s
    assert s["passed"] is True and all(e["passed"] for e in s["expectations"])
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    assert events[0]["event"] == "run_start" and events[-1]["event"] == "run_end"
    # the resolved scenario reruns the same run
    out2 = tmp_path / "rerun"
    assert main(["sim", str(out / "scenario.yaml"), "--out", str(out2), "--quiet", "--no-plots"]) == 0
    t1, _, e1, _ = read_trajectory(out / "trajectory.csv")
    t2, _, e2, _ = read_trajectory(out2 / "trajectory.csv")
    assert np.array_equal(e1, e2)
    # the CSV holds the simulator's numbers exactly
    sc = load_scenario(SCENARIOS / "line-five.yaml")
    assert np.array_equal(e1, simulate(sc).eta)


def test_failed_expectation_exits_1_and_junit(tmp_path, write_yaml, base_scenario):
    base_scenario["expect"] = {"converged_within_s": 0.1}
    p = write_yaml(base_scenario)
    junit = tmp_path / "j.xml"
    code = main(["sim", str(p), "--out", str(tmp_path / "r"), "-q", "--no-plots", "--junit", str(junit)])
    assert code == 1
    s = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert s["passed"] is False and s["expectations"][0]["name"] == "converged_within_s"
    assert "<failure" in junit.read_text()


@pytest.mark.slow
def test_ctrl_c_during_sim_keeps_what_was_simulated(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    from tests.conftest import ROOT

    out = tmp_path / "i"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "swarm_emu",
            "sim",
            str(SCENARIOS / "seven-acoustic.yaml"),
            "--duration-s",
            "3000",
            "--out",
            str(out),
            "-q",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    time.sleep(4.0)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=60) == 130
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted"] is True and s["passed"] is False and 0 < s["duration_s"] < 3000
    t, _, eta, _ = read_trajectory(out / "trajectory.csv")
    assert len(t) == s["samples"] and np.all(np.diff(t) > 0)
    assert (out / "formation_3d.png").exists()
    assert any(
        json.loads(x)["event"] == "interrupted"
        for x in (out / "events.jsonl").read_text().splitlines()
        if '"link"' not in x
    )


def test_weak_components_of_many_graphs_at_once_agree_with_one_at_a_time():
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from swarm_emu.scenario.topology import weak_components, weak_components_series

    rng = np.random.default_rng(5)
    for n in (1, 2, 7, 30, 64, 65, 100):  # (numpy's label propagation up to SMALL_N = 64, scipy past it)
        graphs, want = [], []
        for i in range(50):
            m = int(rng.integers(0, 2 * n + 1))
            recv, send = rng.integers(0, n, m), rng.integers(0, n, m)
            if i == 0:  # a line through every vertex in a random order: the longest path there is
                order = rng.permutation(n)
                recv, send = order[1:], order[:-1]
            g = coo_matrix((np.ones(len(recv)), (recv, send)), shape=(n, n))
            want.append(connected_components(g, directed=True, connection="weak")[0])
            graphs.append((recv, send))
        assert weak_components_series(n, graphs).tolist() == want
        assert [weak_components(n, r, s) for r, s in graphs] == want
        if n in (7, 65):  # five swarms side by side (a batch of seeds): each one's own count
            side = [
                (np.concatenate([r + b * n for b in range(5)]), np.concatenate([s + b * n for b in range(5)]))
                for r, s in graphs
            ]
            assert weak_components_series(5 * n, side, block=n).tolist() == [[w] * 5 for w in want]


def test_range_edges_of_a_series_of_samples_are_each_sample_s_own():
    from link.model import LinkParams, LinkSpec, Override
    from swarm_emu.scenario.topology import range_edges, range_edges_series

    rng = np.random.default_rng(11)
    near = Override(src=frozenset({2, 3}), dst=None, params=LinkParams(range_m=5.0))
    far = Override(src=None, dst=frozenset({1}), params=LinkParams(range_m=80.0))
    for n, link in (
        (1, LinkSpec()),
        (2, LinkSpec(default=LinkParams(range_m=30.0))),
        (7, LinkSpec(default=LinkParams(range_m=30.0), overrides=(near, far))),
        (64, LinkSpec(default=LinkParams(range_m=20.0), overrides=(far,))),
        (70, LinkSpec(default=LinkParams(range_m=20.0))),  # (past BRUTE_N: sample by sample, the same call)
    ):
        ids = list(range(1, n + 1))
        p = rng.uniform(-40, 40, (25, n, 3))
        p[3] = p[3, :1]  # every vehicle at one point: each pair at exactly 0 m
        want = [range_edges(p[s], link, ids) for s in range(len(p))]
        for block in (1, 64, 1 << 20):  # (blocks of one sample, of a few, all at once)
            got = range_edges_series(p, link, ids, block_pairs=block)
            assert len(got) == len(want)
            for (gr, gs), (wr, ws) in zip(got, want):
                assert gr.tolist() == wr.tolist() and gs.tolist() == ws.tolist()
        assert len(want[3][0]) == n * (n - 1)  # (at one point, every pair in range)
        if n >= 7:  # some pairs in range and some not: the ranges decide
            assert len({len(r) for r, _ in want}) > 2


def test_bench_figures_carry_their_precision_not_float_noise():
    from swarm_emu.bench.figures import figure

    assert figure(25.877499999999998) == "25.9" and figure(None) == "-" and figure(0.0034, 3) == "0.003"
