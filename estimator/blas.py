"""One BLAS thread: the filters' 5 x 5 solves in a multi-threaded OpenBLAS on a loaded 2-core
machine are ~10x slower than in one thread, so the service, the benchmarks and the tests run
every BLAS/OpenMP pool with one thread.

:func:`single_thread_env` is the environment for a child process (read before numpy loads);
:func:`limit_blas_threads` sets the same variables in this process and tells the OpenBLAS
libraries numpy and scipy bundle (``numpy.libs/``, ``scipy.libs/``) that are already loaded.
"""

from __future__ import annotations

import ctypes
import glob
import os
import sys

BLAS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
            "NUMEXPR_NUM_THREADS", "NUMBA_NUM_THREADS", "VECLIB_MAXIMUM_THREADS")
# the thread-count setter of each OpenBLAS build numpy / scipy wheels ship
_SETTERS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
            "openblas_set_num_threads64_", "openblas_set_num_threads")


def single_thread_env(env: dict[str, str] | None = None) -> dict[str, str]:
    """``env`` (default: a copy of os.environ) with every BLAS/OpenMP pool set to one thread;
    for child processes, which read these before numpy loads."""
    out = dict(os.environ if env is None else env)
    out.update({k: "1" for k in BLAS_ENV})
    return out


def bundled_openblas(package: str) -> list[str]:
    """The OpenBLAS libraries a wheel bundles next to ``package`` (``numpy.libs/*openblas*``)."""
    module = sys.modules[package]
    return sorted(glob.glob(os.path.join(os.path.dirname(module.__file__) + ".libs",
                                         "*openblas*.so*")))


def limit_blas_threads() -> bool:
    """One BLAS thread from now on: the variables of :data:`BLAS_ENV` (for anything not loaded
    yet) and, for numpy and scipy when already imported, their bundled OpenBLAS through its
    ``*_set_num_threads*`` symbol. True when numpy's OpenBLAS was told (numpy is imported)."""
    import numpy  # noqa: F401  (the library to tell is numpy's)

    for key in BLAS_ENV:
        os.environ[key] = "1"
    told = {}
    for package in ("numpy", "scipy"):
        if sys.modules.get(package) is None:
            continue  # scipy not loaded: it reads OPENBLAS_NUM_THREADS when it loads
        told[package] = any(_tell(path) for path in bundled_openblas(package))
    return told["numpy"]


def _tell(path: str) -> bool:
    try:
        lib = ctypes.CDLL(path)
    except OSError:
        return False
    for name in _SETTERS:
        fn = getattr(lib, name, None)
        if fn is not None:
            fn(ctypes.c_int(1))
            return True
    return False


__all__ = ["BLAS_ENV", "bundled_openblas", "limit_blas_threads", "single_thread_env"]
