"""One BLAS thread (vdyn.estimator.blas): the limiter tells the OpenBLAS numpy and scipy bundle,
as their own thread counters report afterwards, in a fresh process started with the defaults."""

import json
import os
import subprocess
import sys

from vdyn.estimator.blas import BLAS_ENV, single_thread_env

_CHILD = """
import ctypes, json, sys
import numpy, scipy.linalg
from vdyn.estimator.blas import bundled_openblas, limit_blas_threads

def threads():
    out = {}
    for pkg in ("numpy", "scipy"):
        for path in bundled_openblas(pkg):
            lib = ctypes.CDLL(path)
            for name in ("scipy_openblas_get_num_threads64_", "scipy_openblas_get_num_threads",
                         "openblas_get_num_threads64_", "openblas_get_num_threads"):
                if hasattr(lib, name):
                    out[pkg] = getattr(lib, name)()
                    break
    return out

before = threads()
told = limit_blas_threads()
print(json.dumps({"before": before, "told": told, "after": threads()}))
"""


def test_single_thread_env_sets_every_pool():
    env = single_thread_env({"PATH": "/bin", "OMP_NUM_THREADS": "8"})
    assert env["PATH"] == "/bin"
    assert all(env[k] == "1" for k in BLAS_ENV)


def test_limit_tells_numpys_and_scipys_openblas():
    env = {k: v for k, v in os.environ.items() if k not in BLAS_ENV}
    env["OPENBLAS_NUM_THREADS"] = "2"   # a pool of 2 at load, whatever the machine
    out = json.loads(subprocess.run([sys.executable, "-c", _CHILD], capture_output=True,
                                    text=True, env=env, check=True).stdout)
    assert out["told"] is True
    assert set(out["after"]) == {"numpy", "scipy"}
    assert out["before"] == {"numpy": 2, "scipy": 2}
    assert out["after"] == {"numpy": 1, "scipy": 1}

