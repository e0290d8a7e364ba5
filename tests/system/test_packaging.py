"""What users install: the wheel holds every module and shipped scenario of the tree, and a wheel
installed in a fresh virtual environment runs the swarm from a folder outside the checkout.

An editable install reads the source tree and hides a package missing from the wheel (a vehicle that
imports it dies at once in a plain ``pip install .``): these tests build the wheel as pip does.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SKIP = shutil.ignore_patterns(".git", ".venv", "build", "dist", "runs", "*.egg-info", "__pycache__", ".pytest_cache")


def _build_wheel(dest: Path) -> Path:
    """The wheel pip builds from a copy of the tree (nothing of an earlier build in it, nothing left here)."""
    src = dest / "src"
    shutil.copytree(ROOT, src, ignore=SKIP)
    out = dest / "dist"
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(out), str(src)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    (wheel,) = out.glob("swarm_emu-*.whl")
    return wheel


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    return _build_wheel(tmp_path_factory.mktemp("wheel"))


def _expected_files() -> set[str]:
    want = set()
    for pkg in ("swarm_emu", "vehicle", "link"):
        want |= {p.relative_to(ROOT).as_posix() for p in (ROOT / pkg).rglob("*.py")}
    for folder, pkg in (("scenarios", "shipped_scenarios"), ("campaigns", "shipped_campaigns")):
        want |= {
            f"swarm_emu/{pkg}/" + p.relative_to(ROOT / folder).as_posix()
            for p in (ROOT / folder).rglob("*")
            if p.suffix in (".yaml", ".py")
        }
    want.add("swarm_emu/py.typed")
    return want


@pytest.mark.slow
def test_the_wheel_holds_every_module_and_shipped_scenario(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    missing = sorted(_expected_files() - names)
    assert not missing, f"the wheel leaves out {missing}: a plain `pip install .` would not have them"
    stray = sorted(n for n in names if n.endswith(".py") and not n.startswith(("swarm_emu/", "vehicle/", "link/")))
    assert not stray, f"the wheel installs modules outside the project's packages: {stray}"
    entry = zipfile.ZipFile(wheel).read(next(n for n in names if n.endswith("entry_points.txt"))).decode()
    assert "swarm-emu = swarm_emu.__main__:entry" in entry  # (it starts `up`'s fork server, then the CLI)


@pytest.mark.slow
@pytest.mark.network
def test_the_installed_wheel_runs_the_swarm_from_outside_the_checkout(wheel, tmp_path):
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=True)
    py, cli = env_dir / "bin" / "python", env_dir / "bin" / "swarm-emu"
    proc = subprocess.run(
        [str(py), "-m", "pip", "install", "-q", str(wheel)], capture_output=True, text=True, timeout=1200
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    work = tmp_path / "elsewhere"
    (work / "scenarios").mkdir(parents=True)
    for name in ("seven.yaml", "field-cells.yaml"):
        shutil.copy(ROOT / "scenarios" / name, work / "scenarios" / name)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}

    def run(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
        return subprocess.run([str(cli), *args], cwd=work, env=env, capture_output=True, text=True, timeout=timeout)

    # where the installed modules come from: the venv, not this checkout
    where = subprocess.run(
        [str(py), "-c", "import swarm_emu.stack, vehicle, link; print(swarm_emu.stack.__file__)"],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
    )
    assert where.returncode == 0, where.stderr
    assert str(env_dir) in where.stdout and str(ROOT) not in where.stdout, where.stdout

    # a modelled link on a cache nothing has filled yet: the kernels compiled once, before the vehicles start,
    # none by a vehicle itself (twelve compiling at once took 30 s to start; sixty, more than the 60 s allowed)
    field = run(
        "up", "scenarios/field-cells.yaml", "--clock", "lockstep", "--duration-s", "2", "--out", "field", "--no-plots"
    )
    assert field.returncode in (0, 1), field.stdout[-2000:] + field.stderr[-3000:]
    detail = json.loads((work / "field" / "summary.json").read_text())["vehicles_detail"]
    assert [d["kernel_loads"] for d in detail] == [0] * 12

    up = run("up", "scenarios/seven.yaml", "--clock", "lockstep", "--duration-s", "3", "--out", "run", "--no-plots")
    # 3 s is too short to converge: exit 1 (an expectation failed), never a crash or vehicles that could not start
    assert up.returncode == 1, up.stdout[-2000:] + up.stderr[-3000:]
    summary = json.loads((work / "run" / "summary.json").read_text())
    assert summary["converged"] is False
    rows = (work / "run" / "trajectory.csv").read_text().splitlines()
    assert len(rows) > 7 * 100, "every vehicle recorded its 150 steps"
    assert {r.split(",")[1] for r in rows[1:]} == {str(i) for i in range(1, 8)}

    ch = run("channel", "--help")
    assert ch.returncode == 0 and "--model" in ch.stdout, ch.stderr
    fit = run("fit-link", "--help")
    assert fit.returncode == 0, fit.stderr
    bench = run("bench", "sim", "--quick")
    assert bench.returncode == 0 and "vehicle-steps/s" in bench.stdout, bench.stdout + bench.stderr

    # a shipped campaign copied elsewhere: its ../scenarios/faults/... is found among the installed scenarios,
    # and the embedded Dask cluster starts from the installed dependencies
    (work / "campaigns").mkdir()
    shutil.copy(ROOT / "campaigns" / "partition-recovery.yaml", work / "campaigns")
    sweep = run("sweep", "campaigns/partition-recovery.yaml", "--smoke", "--out", "camp", "--no-plots", timeout=600)
    assert sweep.returncode == 0, sweep.stdout[-2000:] + sweep.stderr[-3000:]
    assert (work / "camp" / "results.parquet").is_file() and "campaign PASSED" in sweep.stdout


# What a vehicle-only host (a Dask worker that runs vehicles, docs/hosts.md) imports of the dependencies,
# by import name.  The rest (matplotlib, pyarrow, mcap, cryptography, dask's dashboard) belongs to the
# orchestrator and the tools: a host installed as docs/hosts.md says runs without them.
VEHICLE_HOST_IMPORTS = {
    "numpy",
    "scipy",
    "numba",
    "llvmlite",
    "yaml",
    "pymavlink",
    "fastcrc",
    "msgspec",
    "zenoh",
    "typing_extensions",
    "cython_runtime",
}
VEHICLE_SIDE = [
    "swarm_emu.up.vehicle_main",
    "swarm_emu.up.hostagent",
    "swarm_emu.up.spawner",
    "swarm_emu.up.zygote",
    "swarm_emu.up.tls",
    "swarm_emu.up.access",
    "link.zenoh_transport",
    "link.udp_transport",
    "link.stream_transport",
]


def test_a_vehicle_host_imports_only_what_docs_hosts_md_has_it_install(tmp_path):
    code = (
        "import sys\n"
        + "".join(f"import {m}\n" for m in VEHICLE_SIDE)
        + "print(' '.join(sorted({k.split('.')[0] for k in sys.modules})))"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    third = (
        {m for m in proc.stdout.split() if not m.startswith("_")}
        - set(sys.stdlib_module_names)
        - {"swarm_emu", "vehicle", "link"}
    )
    assert third <= VEHICLE_HOST_IMPORTS, f"a vehicle host would need {sorted(third - VEHICLE_HOST_IMPORTS)} too"
    # and the list in docs/hosts.md names a distribution for each
    doc = (ROOT / "docs" / "hosts.md").read_text()
    for dist in (
        "numpy",
        "scipy",
        "numba",
        "PyYAML",
        "pymavlink",
        "fastcrc",
        "msgspec",
        "eclipse-zenoh",
        "dask[distributed]",
    ):
        assert dist in doc.split("## What a vehicle host installs")[1].split("\n## ")[0], dist
