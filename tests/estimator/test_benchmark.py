"""The bench section runs and reports what ``vdyn bench`` prints (no speed limits here: speed
belongs to ``vdyn bench``), and says which extra to install when filterpy is missing."""

import argparse
import json
import math
import subprocess
import sys

import numpy as np
import pytest
from vdyn.estimator import benchmark
from vdyn.estimator.params import VehicleParams
from vdyn.estimator.stimulus import random_road

from vdyn.cli import main
from vdyn.errors import MissingExtraError

EXTRA_HINT = 'vdyn bench needs the "bench" extra: pip install "vdyn[bench]"'


IMPLEMENTATIONS = ("srukf", "srukf_xo", "ekf", "srukf_numpy", "filterpy_ukf")
# speedup key -> (baseline, the implementation measured against it)
SPEEDUPS = {"srukf_speedup_vs_filterpy": ("filterpy_ukf", "srukf"),
            "ekf_speedup_vs_filterpy": ("filterpy_ukf", "ekf"),
            "srukf_speedup_vs_numpy_reference": ("srukf_numpy", "srukf")}


def test_quick_bench_reports_cycles_and_ratios(compiled_kernels):
    """A finite median <= p99 per implementation, and speedups that are the ratios of the
    medians the same report gives (what a reader of the figures relies on); plain JSON."""
    out = benchmark.run(argparse.Namespace(quick=True))
    assert set(out) == set(IMPLEMENTATIONS) | set(SPEEDUPS)
    for key in IMPLEMENTATIONS:
        assert set(out[key]) == {"cycle_us_median", "cycle_us_p99", "cycles"}, key
        assert math.isfinite(out[key]["cycle_us_p99"]), key
        assert 0 < out[key]["cycle_us_median"] <= out[key]["cycle_us_p99"], key
        assert isinstance(out[key]["cycles"], int) and out[key]["cycles"] > 0, key
    for key, (base, fast) in SPEEDUPS.items():
        assert math.isfinite(out[key]) and out[key] > 0, key
        base_us, fast_us = out[base]["cycle_us_median"], out[fast]["cycle_us_median"]
        assert out[key] * fast_us == pytest.approx(base_us, rel=1e-9), key
    assert json.loads(json.dumps(out)) == out          # ``vdyn bench --json`` prints it


def test_random_road_is_four_seeded_corners():
    p = VehicleParams()
    ys, us = random_road(p, 200, 15.0, seed=4)
    assert ys.shape == (200, 4, 3) and us.shape == (200, 4)
    again, _ = random_road(p, 200, 15.0, seed=4)
    np.testing.assert_array_equal(ys, again)
    assert not np.allclose(ys[:, 0], ys[:, 1])           # each corner on its own road
    # the road moves the car: accelerations and deflection well above the sensor noise alone
    assert np.all(np.isfinite(ys))
    assert np.all(np.std(ys, axis=(0, 1)) > 2.0 * np.array([0.3, 0.2, 0.001]))


@pytest.fixture()
def without_filterpy(monkeypatch):
    for name in [m for m in sys.modules if m == "filterpy" or m.startswith("filterpy.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "filterpy", None)  # import filterpy -> ImportError


def test_without_filterpy_the_section_names_the_extra(without_filterpy):
    with pytest.raises(MissingExtraError, match=EXTRA_HINT.replace("[", r"\[").replace(
            "]", r"\]")):
        benchmark.run(argparse.Namespace(quick=True))


def test_without_filterpy_vdyn_bench_says_it_in_one_line(without_filterpy, capsys):
    assert main(["bench", "--only", "estimator", "--quick"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'pip install "vdyn[bench]"' in err[0]


def test_the_module_imports_without_filterpy():
    code = ("import sys; sys.modules['filterpy'] = None; "
            "import vdyn.estimator.benchmark, vdyn.estimator.fmu.benchmark; print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "ok"
