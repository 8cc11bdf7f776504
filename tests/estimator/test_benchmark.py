"""The bench section runs and reports what the issue asks for (no speed limits here: speed
belongs to ``vdyn bench``)."""

import argparse

from vdyn.estimator import benchmark


def test_quick_bench_reports_cycles_and_ratios(compiled_kernels):
    out = benchmark.run(argparse.Namespace(quick=True))
    for key in ("srukf", "srukf_xo", "ekf", "srukf_numpy", "filterpy_ukf"):
        assert 0 < out[key]["cycle_us_median"] <= out[key]["cycle_us_p99"]
        assert out[key]["cycles"] > 0
    ratio = out["filterpy_ukf"]["cycle_us_median"] / out["srukf"]["cycle_us_median"]
    assert out["srukf_speedup_vs_filterpy"] == ratio
