"""Imports point one way (swarm_emu -> vehicle -> link), swarm_emu's rooms are layered (sim and up
independent), and the pure core imports numpy/scipy only.

The layers are import-linter contracts in pyproject.toml; this test runs them, the linter and the
formatter (ruff, as configured there) on the whole tree, and the type checker (mypy) on what is held
clean.
"""

import ast
import contextlib
import io
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
OURS = {"swarm_emu", "vehicle", "link"}
PURE = [
    "vehicle/kernels.py",
    "vehicle/framing.py",
    "vehicle/kinematics.py",
    "vehicle/dynamics.py",
    "vehicle/consensus.py",
    "vehicle/formation.py",
    "vehicle/wire.py",
    "vehicle/linkbatch.py",
    "link/model.py",
    "link/names.py",
]
ALLOWED_PURE = {
    "numpy",
    "scipy",
    "numba",
    "os",
    "math",
    "dataclasses",
    "typing",
    "__future__",
    "collections",
    "enum",
    "re",
    "functools",
    "itertools",
    "heapq",
    "vehicle",
    "link",
}


def imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


@pytest.mark.parametrize("pkg,forbidden", [("link", {"vehicle", "swarm_emu"}), ("vehicle", {"swarm_emu"})])
def test_import_direction(pkg, forbidden):
    for f in sorted((ROOT / pkg).rglob("*.py")):
        bad = imports(f) & forbidden
        assert not bad, f"{f.relative_to(ROOT)} imports {bad}: imports must point swarm_emu -> vehicle -> link"


@pytest.mark.parametrize("rel", PURE)
def test_pure_core_imports_numpy_and_scipy_only(rel):
    bad = imports(ROOT / rel) - ALLOWED_PURE
    assert not bad, f"{rel} is pure core but imports {bad}"


# A module holds one concept a reader takes in at once: under 600 lines as ruff format lays them out.  (The
# rule was 500 lines before the formatter; formatting the tree took it from 31,650 lines to 37,432, +18%,
# one argument a line where a signature does not fit: the same concepts, laid out taller.)
MAX_MODULE_LINES = 600


def test_modules_stay_small_and_documented():
    for pkg in OURS:
        for f in (ROOT / pkg).rglob("*.py"):
            text = f.read_text()
            n = len(text.splitlines())
            assert n < MAX_MODULE_LINES, f"{f} is {n} lines, over {MAX_MODULE_LINES}: split it by concept"
            if f.name != "__main__.py":
                assert ast.get_docstring(ast.parse(text)), f"{f} has no module docstring"


def test_import_linter_contracts_hold():
    from importlinter import cli  # (the test extra: never skipped)

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = cli.lint_imports(config_filename=str(ROOT / "pyproject.toml"))
    text = out.getvalue()
    assert code == 0, text
    assert "4 kept, 0 broken" in text, text


def test_every_vehicle_module_has_a_layer_in_its_rooms_contract():
    """A module left out of vehicle's layers could import any other: each one has its place."""
    import tomllib

    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    rooms = next(c for c in cfg["tool"]["importlinter"]["contracts"] if c["name"].startswith("vehicle's rooms"))
    placed = {m.strip() for layer in rooms["layers"] for m in layer.split("|")}
    modules = {f"vehicle.{f.stem}" for f in (ROOT / "vehicle").glob("*.py") if f.stem != "__init__"}
    assert modules - placed == set(), "vehicle modules with no layer in pyproject.toml"
    assert placed - modules == set(), "layers naming no module"


def test_the_tree_is_clean_under_the_linter():
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-m", "ruff", "check", "--no-cache", "swarm_emu", "vehicle", "link", "tests"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stdout + out.stderr


def test_the_tree_is_as_the_formatter_lays_it_out():
    """``ruff format`` (configured in pyproject.toml) would change nothing: run it before committing."""
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-m", "ruff", "format", "--check", "--no-cache", "."],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, "run `ruff format .`:\n" + out.stdout + out.stderr


def test_the_tree_type_checks_clean_under_mypy():
    """swarm_emu/, vehicle/ and link/ hold no type error (mypy as configured in pyproject.toml, whose one
    baseline, the scenario declarations' msgspec annotations, says why)."""
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-m", "mypy", "swarm_emu", "vehicle", "link"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stdout + out.stderr


def test_no_vehicle_or_link_model_module_does_pymavlink_io():
    """pymavlink's dialect (encoding, parsing) is the codec's; its I/O (mavutil: sockets, files) is not."""
    for pkg in ("vehicle", "link"):
        for f in sorted((ROOT / pkg).rglob("*.py")):
            tree = ast.parse(f.read_text())
            for node in ast.walk(tree):
                names = (
                    [a.name for a in node.names]
                    if isinstance(node, ast.Import)
                    else (
                        [f"{node.module}.{a.name}" for a in node.names]
                        if isinstance(node, ast.ImportFrom) and node.module
                        else []
                    )
                )
                assert not any(n.startswith("pymavlink.mavutil") for n in names), f"{f} imports pymavlink.mavutil"


def test_rooms_are_packages_with_a_docstring():
    rooms = {p.parent.name for p in (ROOT / "swarm_emu").glob("*/__init__.py")}
    assert {"scenario", "sim", "up", "results", "bench"} <= rooms
    top = {p.stem for p in (ROOT / "swarm_emu").glob("*.py")}
    assert top == {"__init__", "__main__", "cli", "errors", "files"}, (
        f"only cli, errors and files at the top, not {top}"
    )


def test_the_code_cites_the_project_s_own_docs_and_each_cited_section_exists():
    import re

    cite = re.compile(r"(DESIGN\.md|docs/[a-z-]+\.md)(?: section (\d+))?")
    found = 0
    for pkg in ("swarm_emu", "vehicle", "link", "tests"):
        for f in (ROOT / pkg).rglob("*.py"):
            if f.resolve() == Path(__file__).resolve():
                continue
            for m in cite.finditer(f.read_text(encoding="utf-8")):
                found += 1
                assert m.group(1) != "DESIGN.md", f"{f}: cites DESIGN.md, which is not the project's: cite docs/"
                doc = ROOT / m.group(1)
                assert doc.is_file(), f"{f}: cites {m.group(1)}, which is not there"
                if m.group(2):
                    assert re.search(rf"^## {m.group(2)}\. ", doc.read_text(encoding="utf-8"), re.M), (
                        f"{f}: cites {m.group(0)}, which {m.group(1)} does not have"
                    )
    assert found >= 7


def test_every_module_and_subpackage_is_named_in_its_package_s_docstring():
    import re

    for init in [
        *(ROOT / "swarm_emu").rglob("__init__.py"),
        ROOT / "vehicle" / "__init__.py",
        ROOT / "link" / "__init__.py",
    ]:
        if "shipped" in str(init):
            continue
        doc = ast.get_docstring(ast.parse(init.read_text(encoding="utf-8"))) or ""
        names = [p.stem for p in init.parent.glob("*.py") if p.stem not in ("__init__", "__main__")]
        names += [p.name for p in init.parent.iterdir() if (p / "__init__.py").is_file()]
        missing = sorted(n for n in names if not re.search(rf"(?<![\w.]){re.escape(n)}\b", doc))
        assert not missing, f"{init.relative_to(ROOT)}'s docstring does not name {missing}"


def test_every_test_module_has_a_basename_of_its_own():
    """pytest (rootdir-relative imports, no __init__ in the test folders) refuses to collect a tree where a
    unit and a system test share a basename: the whole run stops at collection, which `pytest` alone
    (the unit tests) never shows."""
    seen: dict[str, Path] = {}
    clash = []
    for p in sorted((ROOT / "tests").rglob("test_*.py")):
        if p.name in seen:
            clash.append(f"{seen[p.name].relative_to(ROOT)} and {p.relative_to(ROOT)}")
        seen.setdefault(p.name, p)
    assert not clash, "test modules sharing a basename: " + "; ".join(clash)
