"""The machine's CPU over a run (swarm_emu.up.hostcpu): read from /proc/stat, and a test's real-time bound
widened by what the host took (tests/conftest.py misses_within)."""

from __future__ import annotations

import pytest

from swarm_emu.up.hostcpu import CpuTimes, cpu_between, read_cpu_times
from tests.conftest import misses_within


def _stat(tmp_path, line: str):
    p = tmp_path / "stat"
    p.write_text(line + "\ncpu0 1 2 3 4 5 6 7 8 0 0\n")
    return p


def test_the_summed_cpu_line_is_read_busy_and_stolen_apart(tmp_path):
    # user nice system idle iowait irq softirq steal guest guest_nice
    t = read_cpu_times(_stat(tmp_path, "cpu  100 5 40 800 20 3 2 30 50 0"))
    assert t == CpuTimes(total=1000, busy=150, steal=30)  # guest time is counted in user already
    assert read_cpu_times(_stat(tmp_path, "cpu  100 5 40 800")) == CpuTimes(total=945, busy=145, steal=0)
    assert read_cpu_times(tmp_path / "absent") is None
    assert read_cpu_times(_stat(tmp_path, "intr 1 2 3")) is None


def test_the_shares_are_of_all_the_cores_time_between_two_readings():
    a, b = CpuTimes(total=1000, busy=150, steal=30), CpuTimes(total=3000, busy=1150, steal=130)
    got = cpu_between(a, b)
    assert got["busy_pct"] == 50.0 and got["steal_pct"] == 5.0 and got["cores"] >= 1
    assert cpu_between(None, b)["steal_pct"] is None and cpu_between(b, b)["busy_pct"] is None


def test_this_machine_reads_and_its_counters_only_grow():
    a = read_cpu_times()
    sum(i * i for i in range(200_000))
    b = read_cpu_times()
    if a is None:  # (not Linux)
        assert b is None
        return
    assert b.total >= a.total and b.busy >= a.busy and b.steal >= a.steal


def test_a_real_time_bound_widens_by_three_times_the_stolen_share_only():
    run = {"deadline_miss_rate": 0.13}
    assert not misses_within({**run, "host_cpu": {"steal_pct": 2.0}}, 0.05)  # under 0.05 + 0.06
    assert misses_within({**run, "host_cpu": {"steal_pct": 3.0}}, 0.05)  # under 0.05 + 0.09
    assert not misses_within({**run, "host_cpu": None}, 0.05)  # (not Linux, or a run before it was said)
    assert not misses_within({**run, "host_cpu": {"steal_pct": None}}, 0.05)
    assert misses_within({"deadline_miss_rate": 0.04}, 0.05)


def test_a_bench_line_says_the_cpu_its_host_took_only_when_worth_saying():
    from swarm_emu.bench.scale import _line

    row = {
        "misses_pct": 1.0,
        "age_p99_ms": 30.0,
        "cpu_ms_per_step": 0.5,
        "balanced": True,
        "not_heard": 0,
        "decisions": 10,
        "steal_pct": 0.2,
    }
    assert "stolen" not in _line("case", [row, {**row, "steal_pct": None}])
    assert _line("case", [row, {**row, "steal_pct": 3.04}]).endswith("CPU stolen up to 3.0%")


def test_bench_scale_holds_a_case_to_the_models_own_state_age_as_well_as_the_delays():
    from swarm_emu.bench.scale import _bound_note, _bounds

    b = _bounds("faults", 120.0, 50.0)  # (a 50% loss burst: the model's own p99 is past delay + 2 periods)
    assert b["delay_plus_2_periods_ms"] == pytest.approx(60.0 + 2.33 * 2 + 40.0)
    assert b["model_plus_1_period_ms"] == pytest.approx(140.0)
    assert "= 105 ms" in _bound_note(b) and "(sim) 120 + 1 period = 140 ms" in _bound_note(b)
    acoustic = _bounds("acoustic", 995.0, 50.0)  # (no single modelled delay: the model's bound alone)
    assert acoustic["delay_plus_2_periods_ms"] is None and acoustic["model_plus_1_period_ms"] == pytest.approx(1015.0)
    assert _bound_note(_bounds("acoustic", None, 50.0)) == ""


def test_bench_scale_times_the_target_command_on_both_transports_and_with_bytecode_cached_if_asked():
    from swarm_emu.bench.scale import _lockstep_variants

    plain = _lockstep_variants(None)
    assert list(plain) == ["sim", "up zenoh", "up mavlink"]
    for name in ("up zenoh", "up mavlink"):
        argv, env = plain[name]
        assert env is None
        assert argv[argv.index("--clock") + 1] == "lockstep" and "--no-plots" in argv
        assert argv[argv.index("--gcs") + 1] == "none"  # (the command the target names, on both transports)
    assert "--transport" not in plain["up zenoh"][0]  # (zenoh: the default)
    assert plain["up mavlink"][0][-2:] == ["--transport", "mavlink"]
    cached = _lockstep_variants({"PYTHONPYCACHEPREFIX": "/x"})
    assert cached["up mavlink, bytecode cached"] == (plain["up mavlink"][0], {"PYTHONPYCACHEPREFIX": "/x"})
    assert set(cached) - set(plain) == {"up zenoh, bytecode cached", "up mavlink, bytecode cached"}
