"""Road generators against their definitions (ISO 8608, paper eq. 7), obstacles, rig sweep."""

import math

import numpy as np
import pytest
from scipy.signal import welch
from vdyn.hil import roads


def band_ratios(height, dx, psd_fn, lo=0.05, hi=5.0, bands=12):
    """Measured / target PSD averaged over log-spaced wavenumber bands in [lo, hi]."""
    n, g = welch(height, fs=1.0 / dx, nperseg=1 << 15, window="hann")
    edges = np.geomspace(lo, hi, bands + 1)
    out = []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        sel = (n >= a) & (n < b)
        out.append(g[sel].mean() / psd_fn(n[sel]).mean())
    return np.array(out)


@pytest.mark.parametrize("road_class", ["A", "C", "E"])
def test_iso8608_psd_within_15_percent(road_class):
    rng = np.random.default_rng(11)
    left, right = roads.random_tracks(0.0, 4000.0, rng, road_class=road_class)
    for tr in (left, right):
        ratios = band_ratios(tr.height, tr.dx, lambda n: roads.iso_psd(n, road_class))
        assert np.all(np.abs(ratios - 1) < 0.15), ratios


def test_iso_class_values_and_slope():
    assert roads.iso_psd(0.1, "B") == pytest.approx(64e-6)
    assert roads.iso_psd(0.2, "B") == pytest.approx(16e-6)  # (n/n0)^-2
    assert roads.iso_psd(0.1, "D") / roads.iso_psd(0.1, "C") == pytest.approx(4.0)


def test_eq7_road_psd():
    rng = np.random.default_rng(5)
    beta = 0.5
    left, _ = roads.random_tracks(0.0, 4000.0, rng, road_class="B", model="eq7", beta=beta)
    alpha = roads.eq7_alpha_for_class("B")
    ratios = band_ratios(left.height, left.dx, lambda n: roads.eq7_psd(n, alpha, beta))
    assert np.all(np.abs(ratios - 1) < 0.15), ratios


def test_tracks_differ_but_share_long_waves_and_slope_is_the_derivative():
    rng = np.random.default_rng(2)
    left, right = roads.random_tracks(0.0, 2000.0, rng, road_class="C")
    assert not np.allclose(left.height, right.height)
    c = np.corrcoef(left.height, right.height)[0, 1]
    assert 0.3 < c < 0.99
    num = np.gradient(left.height, left.dx)
    assert np.corrcoef(num, left.slope)[0, 1] > 0.99


def test_rear_wheels_follow_the_front_delayed_by_wheelbase_over_speed():
    rng = np.random.default_rng(4)
    left, right = roads.random_tracks(-10.0, 300.0, rng, road_class="B")
    v, wb = 20.0, 2.5
    road = roads.RoadInput(left, right, v, (0.0, 0.0, -wb, -wb))
    t = np.linspace(1.0, 5.0, 500)
    z, zd = road.at(t)
    z_late, zd_late = road.at(t - wb / v)
    assert np.allclose(z[:, 2], z_late[:, 0]) and np.allclose(z[:, 3], z_late[:, 1])
    assert np.allclose(zd[:, 2], zd_late[:, 0])
    assert not np.allclose(z[:, 0], z[:, 1])


def test_curb_is_smoothed_by_the_tire_and_pothole_is_bridged():
    obs = (roads.Obstacle("curb", 5.0, 0.08, side="left"),
           roads.Obstacle("pothole", 20.0, 0.05, 0.1, side="right"))
    left, right = roads.obstacle_tracks(obs, 0.0, 30.0)
    s = left.s0 + left.dx * np.arange(left.height.size)
    assert left.height[s > 6.0].min() == pytest.approx(0.08)
    assert np.abs(np.diff(left.height)).max() < 0.08 / 4  # no step: an arc over several cm
    # a rolling circle of 0.3 m over a 0.1 m hole sinks sqrt(R^2)-sqrt(R^2-0.05^2) ~ 4 mm
    sink = 0.3 - math.sqrt(0.3**2 - 0.05**2)
    assert -right.height.min() == pytest.approx(sink, abs=1e-3)
    assert np.all(right.height[s < 15] == 0.0) and np.all(left.height[s < 4] == 0.0)


def test_obstacle_velocity_is_the_rate_of_the_obstacle_height():
    obs = (roads.Obstacle("bump", 10.0, 0.06, 0.5),)
    ol, orr = roads.obstacle_tracks(obs, -5.0, 40.0)
    road = roads.RoadInput(ol, orr, 8.0, (0.0, 0.0, -2.5, -2.5), obstacle=(ol, orr))
    t = np.arange(0.0, 3.0, 1e-4)
    z, _ = road.at(t)
    xd_o = road.obstacle_velocity(t)
    from scipy.integrate import cumulative_trapezoid

    assert np.allclose(cumulative_trapezoid(xd_o[:, 0], t, initial=0.0), z[:, 0], atol=5e-4)
    assert np.allclose(cumulative_trapezoid(xd_o[:, 2], t, initial=0.0), z[:, 2], atol=5e-4)
    assert xd_o[:, 0].max() > 0.5  # 6 cm over 0.5 m at 8 m/s


def test_preview_moves_the_road_state_by_exactly_the_obstacle_height():
    """Held over each 4 ms prediction step (eq. 12), the setup-1 xd_o adds up to the obstacle's
    height at every sample, also over a curb's short enveloped flank; setups 2 and 3 are that
    scaled by 0.5 and 50 ms late."""
    from vdyn.hil.simulate import PREVIEW_DELAY, PREVIEW_SCALE, preview

    obs = (roads.Obstacle("curb", 10.0, 0.08, 0.0), roads.Obstacle("pothole", 20.0, 0.05, 0.4))
    ol, orr = roads.obstacle_tracks(obs, -5.0, 40.0)
    road = roads.RoadInput(ol, orr, 10.0, (0.0, 0.0, -2.5, -2.5), obstacle=(ol, orr))
    T = 0.004
    t = T * np.arange(1000)
    for setup, scale, late in ((1, 1.0, 0.0), (2, PREVIEW_SCALE, 0.0),
                               (3, PREVIEW_SCALE, PREVIEW_DELAY)):
        xd_o = preview(road, t, setup, T)
        h = road.obstacle_height(t - late)
        rise = np.cumsum(xd_o * T, axis=0)
        assert np.allclose(rise[1:], scale * (h[1:] - h[0]), atol=1e-12), setup
    assert h[:, 0].max() == pytest.approx(0.08)
    assert preview(road, t, 0, T) is None


@pytest.mark.parametrize("phase", [(0, 0, 0, 0), (0, math.pi, 0, math.pi)])
def test_rig_sweep_velocity_is_the_derivative(phase):
    rig = roads.RigInput(0.5, 20.0, 20.0, phase=phase)
    t = np.arange(0.0, 20.0, 1e-4)
    z, zd = rig.at(t)
    num = np.gradient(z, t, axis=0)
    inner = slice(1, -1)
    # 1 %: the numerical derivative is off at the kinks (ramp end, amplitude corner)
    assert np.max(np.abs(num - zd)[inner]) < 1e-2 * np.max(np.abs(zd))
    assert np.max(np.abs(z)) <= 0.015 + 1e-12
    if phase[1]:
        assert np.allclose(z[:, 1], -z[:, 0])
