"""vehicle.jitenv: numba's BLAS probe without the scipy.linalg package, and everything still working."""

from __future__ import annotations

import subprocess
import sys

_PROBE = """
import sys
import numpy as np
import vehicle.kernels as K
K.to_wire_k(np.zeros((2, 6)), np.zeros((2, 6)))  # numba's first cache load (or compile): its BLAS probe
print("package" if "scipy.linalg" in sys.modules else "no package")
print(all(m in sys.modules for m in ("scipy.linalg.cython_blas", "scipy.linalg.cython_lapack")))
import numba
import scipy.linalg
@numba.njit
def dot(a, b):
    return np.dot(a, b)
@numba.njit
def solve(a, b):
    return np.linalg.solve(a, b)
print(dot(np.arange(3.0), np.arange(3.0)), solve(np.eye(2) * 2, np.ones(2)).tolist())
print(scipy.linalg.solve(np.eye(2) * 4, np.ones(2)).tolist(), scipy.linalg.blas.ddot(np.ones(2), np.ones(2)))
"""


def _run(code: str) -> list[str]:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return out.stdout.splitlines()


def test_numba_s_first_kernel_needs_no_scipy_linalg_package_and_blas_still_works():
    said = _run(_PROBE)
    assert said[:2] == ["no package", "True"]  # (the package is 0.2-0.3 s of imports)
    assert said[2] == "5.0 [0.5, 0.5]"  # numba's BLAS (dot) and LAPACK (solve), bound to the preloaded modules
    assert said[3] == "[0.25, 0.25] 2.0"  # and the package imported whole afterwards


def test_with_scipy_linalg_imported_first_nothing_is_done():
    said = _run("import scipy.linalg\n" + _PROBE)
    assert said[:2] == ["package", "True"] and said[2] == "5.0 [0.5, 0.5]"
