"""What a process needs before numba compiles or loads its first kernel, in one place: every module
with compiled kernels imports this before numba.

- ``NUMBA_DISABLE_INTEL_SVML=1``: scalar libm everywhere, so a kernel's results do not depend on how
  many vehicles a loop vectorises over (and equal the Python references, ``LinkReceiver`` among them).
- numba's BLAS probe made cheap.  numba's first compile or cache load (``numba.np.arraymath``, imported
  by its target's first refresh) checks that BLAS is there by importing ``scipy.linalg.cython_blas``,
  and importing that by name imports the ``scipy.linalg`` package first: 0.2-0.3 s with scipy 1.17,
  whose array-API layer touches every numpy submodule (``numpy.f2py`` among them).  That was a third of
  the fork server's warm-up (what a short `up` waits for) and a fifth of a small `sim` command.  The
  two Cython modules numba binds, ``cython_blas`` and ``cython_lapack``, are loaded here under their
  own names without their package: numba's probe and its C helpers (and any Cython module cimporting
  them) find them in ``sys.modules``.  The package itself is imported, whole, by whoever first imports
  it; only ``scipy.linalg.cython_blas`` as an attribute of it is then missing (nothing of ours or of
  numba's reads it so; ``tests/system/test_jitenv.py`` holds numba's BLAS and scipy.linalg to working).
  With scipy.linalg imported already, or on any surprise, nothing is done.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import os
import sys

__all__ = ["CYTHON_BLAS"]

os.environ.setdefault("NUMBA_DISABLE_INTEL_SVML", "1")

CYTHON_BLAS = ("scipy.linalg.cython_blas", "scipy.linalg.cython_lapack")


def _preload_cython_blas() -> None:
    if "scipy.linalg" in sys.modules or any(name in sys.modules for name in CYTHON_BLAS):
        return
    try:
        package = importlib.util.find_spec("scipy.linalg")  # (imports scipy's own package only: light)
        if package is None or not package.submodule_search_locations:
            return
        for full in CYTHON_BLAS:
            found = importlib.machinery.PathFinder.find_spec(
                full.rsplit(".", 1)[1], list(package.submodule_search_locations)
            )
            if found is None or found.origin is None:
                raise ImportError(full)
            spec = importlib.util.spec_from_file_location(full, found.origin)
            if spec is None or spec.loader is None:
                raise ImportError(full)
            module = importlib.util.module_from_spec(spec)
            sys.modules[full] = module
            spec.loader.exec_module(module)
    except Exception:  # noqa: BLE001 - numba then imports them its own way, package and all
        for full in CYTHON_BLAS:
            sys.modules.pop(full, None)


_preload_cython_blas()
