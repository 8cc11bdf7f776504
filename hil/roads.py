"""Road excitations of the simulated world: ISO 8608 random roads, the paper's eq. 7 road, the
four-post rig sine sweep, and obstacle events (bump, curb, pothole) seen through a tire envelope.

A :class:`Track` is a spatial profile (height and slope on a fine grid along the path, m and
m/m); :class:`RoadInput` turns two tracks (left, right) and a speed into the road height and
vertical velocity under each wheel at any time: the rear wheels run on the front profile delayed
by wheelbase/speed. The rig sweep is a :class:`RigInput` (time functions, standstill).

ISO 8608 (displacement PSD, one-sided, n in cycles/m)::

    G_d(n) = G_d(n0) (n / n0)^-2,   n0 = 0.1 cycles/m

with the class values G_d(n0) = 16e-6 (A), 64e-6 (B), 256e-6 (C), 1024e-6 (D), 4096e-6 (E) m^3.
The profile is a sum of sinusoids with random phases (FFT synthesis, the project's one
random-road generator, :mod:`vdyn.estimator.stimulus`) between ``N_MIN`` and ``N_MAX``
cycles/m. The right track shares the left track's long waves (coherence
``1 / (1 + (n track / 0.5)^2)``), so the car heaves more than it rolls, as on real roads.

Paper eq. 7 road: Phi_h(omega) = alpha v / (beta^2 v^2 + omega^2), i.e. in space the one-sided
PSD ``alpha / (beta^2 + Omega^2)`` (Omega rad/m), first-order filtered white noise.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from vdyn.estimator.stimulus import grid_size, random_spectrum, spectrum_profile

from vdyn.errors import HilError

Array = NDArray[np.float64]

ISO_CLASSES: dict[str, float] = {
    "A": 16e-6, "B": 64e-6, "C": 256e-6, "D": 1024e-6, "E": 4096e-6, "F": 16384e-6,
}
N0 = 0.1  # cycles/m, ISO 8608 reference wavenumber
N_MIN = 0.01  # cycles/m, longest wave synthesised (100 m)
N_MAX = 10.0  # cycles/m, shortest wave synthesised (0.1 m, about a tire contact patch)
DX = 0.01  # m, grid of the spatial profiles
TIRE_RADIUS = 0.3  # m, rolling circle of the obstacle envelope


def iso_psd(n: Array | float, road_class: str) -> Array:
    """G_d(n) of an ISO 8608 class, m^3 (one-sided, n in cycles/m)."""
    try:
        g0 = ISO_CLASSES[road_class.upper()]
    except KeyError:
        raise HilError(f'unknown ISO 8608 road class "{road_class}" '
                       f'(known: {", ".join(ISO_CLASSES)})') from None
    n = np.asarray(n, dtype=float)
    return g0 * (np.maximum(n, 1e-12) / N0) ** -2


def eq7_psd(n: Array | float, alpha: float, beta: float) -> Array:
    """Paper eq. 7 in space as a one-sided PSD per cycles/m: 2 pi alpha / (beta^2 + (2 pi n)^2)."""
    omega = 2.0 * math.pi * np.asarray(n, dtype=float)
    return 2.0 * math.pi * alpha / (beta**2 + omega**2)


def eq7_alpha_for_class(road_class: str) -> float:
    """alpha of eq. 7 whose short-wave asymptote equals the ISO class: G_d(n0) n0^2 / 1."""
    return ISO_CLASSES[road_class.upper()] * N0**2 * 2.0 * math.pi


@dataclass(frozen=True)
class Track:
    """A spatial profile: ``height[k]`` and ``slope[k]`` at s = s0 + k dx (m, m/m)."""

    s0: float
    dx: float
    height: Array
    slope: Array

    def at(self, s: Array) -> tuple[Array, Array]:
        """(height, slope) at path positions s by linear interpolation (flat outside)."""
        grid = self.s0 + self.dx * np.arange(self.height.size)
        return (np.interp(s, grid, self.height, left=self.height[0], right=self.height[-1]),
                np.interp(s, grid, self.slope, left=0.0, right=0.0))

    def __add__(self, other: Track) -> Track:
        if (self.s0, self.dx, self.height.size) != (other.s0, other.dx, other.height.size):
            raise HilError("tracks on different grids cannot be added")
        return Track(self.s0, self.dx, self.height + other.height, self.slope + other.slope)


def _grid(s_min: float, s_max: float, dx: float) -> tuple[float, int]:
    return s_min, grid_size(s_max - s_min, dx)


def random_tracks(s_min: float, s_max: float, rng: np.random.Generator, *,
                  road_class: str = "B", model: str = "iso", beta: float = 0.1,
                  track_width: float = 1.55, dx: float = DX) -> tuple[Track, Track]:
    """Left and right random tracks covering [s_min, s_max] (ISO 8608 or paper eq. 7).

    Each track = sqrt(coh) common + sqrt(1 - coh) own per wavenumber, so both have the PSD."""
    s0, size = _grid(s_min, s_max, dx)
    n_k = np.fft.rfftfreq(size, dx)
    band = (n_k >= N_MIN) & (n_k <= N_MAX)
    if model == "iso":
        g = np.where(band, iso_psd(n_k, road_class), 0.0)
    elif model == "eq7":
        g = np.where(band, eq7_psd(n_k, eq7_alpha_for_class(road_class), beta), 0.0)
    else:
        raise HilError(f'unknown road model "{model}" (known: iso, eq7)')
    coh = 1.0 / (1.0 + (n_k * track_width / 0.5) ** 2)
    common, own_l, own_r = (random_spectrum(g, rng, size, dx) for _ in range(3))
    tracks = []
    for own in (own_l, own_r):
        h, d = spectrum_profile(np.sqrt(coh) * common + np.sqrt(1.0 - coh) * own, n_k, size)
        tracks.append(Track(s0, dx, h, d))
    return tracks[0], tracks[1]


def flat_track(s_min: float, s_max: float, dx: float = DX) -> Track:
    s0, size = _grid(s_min, s_max, dx)
    return Track(s0, dx, np.zeros(size), np.zeros(size))


# --- obstacles --------------------------------------------------------------------------------

OBSTACLE_KINDS = ("bump", "curb", "pothole")


@dataclass(frozen=True)
class Obstacle:
    """An event at path position ``at`` (m): a cosine ``bump`` (height, length), a ``curb`` step
    up by height (down if negative), a ``pothole`` (depth = height, length, vertical edges);
    ``side`` "left", "right" or "both"."""

    kind: str
    at: float
    height: float
    length: float = 0.5
    side: str = "both"

    def __post_init__(self) -> None:
        if self.kind not in OBSTACLE_KINDS:
            raise HilError(f'unknown obstacle "{self.kind}" (known: {", ".join(OBSTACLE_KINDS)})')
        if self.side not in ("left", "right", "both"):
            raise HilError(f'obstacle side must be left, right or both, not "{self.side}"')

    def raw(self, s: Array) -> Array:
        """The obstacle's surface height at s (before the tire envelope), m."""
        u = s - self.at
        if self.kind == "bump":
            inside = (u >= 0) & (u <= self.length)
            return np.where(inside, 0.5 * self.height * (1 - np.cos(2 * np.pi * u / self.length)),
                            0.0)
        if self.kind == "curb":
            return np.where(u >= 0, self.height, 0.0)
        return np.where((u >= 0) & (u <= self.length), -abs(self.height), 0.0)


def tire_envelope(height: Array, dx: float, radius: float = TIRE_RADIUS) -> Array:
    """Effective road under a rigid rolling circle: max over |u| <= R of z(s+u) + sqrt(R^2-u^2)
    - R. Smooths a curb's step into an arc and lets the wheel bridge a short pothole."""
    m = int(radius / dx)
    out = height.copy()
    n = height.size
    for k in range(1, m + 1):
        drop = radius - math.sqrt(radius**2 - (k * dx) ** 2)
        shifted_fwd = np.concatenate([height[k:], np.full(k, height[-1])]) - drop
        shifted_back = np.concatenate([np.full(k, height[0]), height[:n - k]]) - drop
        np.maximum(out, shifted_fwd, out=out)
        np.maximum(out, shifted_back, out=out)
    return out


def obstacle_tracks(obstacles: Sequence[Obstacle], s_min: float, s_max: float,
                    dx: float = 0.005) -> tuple[Track, Track]:
    """Left and right obstacle-only tracks (tire envelope applied), on a fine grid."""
    s0, size = _grid(s_min, s_max, dx)
    s = s0 + dx * np.arange(size)
    out = []
    for side in ("left", "right"):
        z = np.zeros(size)
        for ob in obstacles:
            if ob.side in (side, "both"):
                z += ob.raw(s)
        z = tire_envelope(z, dx)
        out.append(Track(s0, dx, z, np.gradient(z, dx)))
    return out[0], out[1]


# --- what the wheels see ----------------------------------------------------------------------

@dataclass(frozen=True)
class RoadInput:
    """Two tracks driven at constant ``speed`` (m/s): wheel i at path position
    s_i(t) = speed t + x_i - x_front (rear wheels behind by the wheelbase).

    ``obstacle`` holds the obstacle-only tracks, the source of the preview signal xd_o."""

    left: Track
    right: Track
    speed: float
    wheel_offsets: tuple[float, float, float, float]  # s offset of FL FR RL RR, m
    obstacle: tuple[Track, Track] | None = None

    def _side(self, c: int) -> int:
        return c % 2  # FL, RL -> left (0); FR, RR -> right (1)

    def at(self, t: Array) -> tuple[Array, Array]:
        """Road height (m) and vertical velocity (m/s) under each wheel, shape (len(t), 4)."""
        t = np.asarray(t, dtype=float)
        z = np.empty((t.size, 4))
        zd = np.empty((t.size, 4))
        for c in range(4):
            tr = (self.left, self.right)[self._side(c)]
            h, slope = tr.at(self.speed * t + self.wheel_offsets[c])
            z[:, c] = h
            zd[:, c] = slope * self.speed
        return z, zd

    def _obstacle(self, t: Array, which: int) -> Array:
        t = np.asarray(t, dtype=float)
        out = np.zeros((t.size, 4))
        if self.obstacle is None:
            return out
        for c in range(4):
            tr = self.obstacle[self._side(c)]
            out[:, c] = tr.at(self.speed * t + self.wheel_offsets[c])[which]
        return out

    def obstacle_height(self, t: Array) -> Array:
        """The obstacle-only height under each wheel, m, (len(t), 4)."""
        return self._obstacle(t, 0)

    def obstacle_velocity(self, t: Array) -> Array:
        """d/dt of the obstacle-only height under each wheel at the instants t, (len(t), 4)."""
        return self._obstacle(t, 1) * self.speed

    def obstacle_rate(self, t: Array, interval: float) -> Array:
        """The mean obstacle velocity over the interval (t - interval, t] under each wheel:
        the height change over it divided by ``interval``, (len(t), 4). This is the xd_o an
        observer holds over its prediction step to t (eq. 12): it moves x_g by exactly the
        obstacle's rise, where the instantaneous velocity at t would lead by up to a step and,
        on a curb's short enveloped flank, overshoot the height."""
        t = np.asarray(t, dtype=float)
        return (self.obstacle_height(t) - self.obstacle_height(t - interval)) / interval


@dataclass(frozen=True)
class RigInput:
    """Four-post rig at standstill: a logarithmic sine sweep of the post heights.

    Amplitude min(a_max, v_max / (2 pi f)) (constant displacement at low, constant velocity at
    high frequency); ``phase`` (4,) in rad per post: 0 in phase, pi on the right posts for roll,
    pi on the rear posts for pitch."""

    f_start: float
    f_end: float
    duration: float
    a_max: float = 0.015
    v_max: float = 0.12
    phase: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    speed: float = 0.0
    obstacle: None = None

    def at(self, t: Array) -> tuple[Array, Array]:
        t = np.asarray(t, dtype=float)
        k = math.log(self.f_end / self.f_start) / self.duration
        tc = np.clip(t, 0.0, self.duration)
        arg = 2 * math.pi * self.f_start * (np.exp(k * tc) - 1.0) / k  # instantaneous phase
        f = self.f_start * np.exp(k * tc)
        amp = np.minimum(self.a_max, self.v_max / (2 * math.pi * f))
        tr = np.clip(t, 0.0, 1.0)  # 1 s raised-cosine fade-in from rest
        ramp = 0.5 * (1.0 - np.cos(np.pi * tr))
        dramp = np.where((t > 0.0) & (t < 1.0), 0.5 * np.pi * np.sin(np.pi * tr), 0.0)
        damp = np.where((amp < self.a_max) & (t < self.duration), -amp * k, 0.0)  # d(amp)/dt
        z = np.empty((t.size, 4))
        zd = np.empty((t.size, 4))
        for c in range(4):
            ph = arg + self.phase[c]
            z[:, c] = ramp * amp * np.sin(ph)
            zd[:, c] = (dramp * amp * np.sin(ph) + ramp * damp * np.sin(ph)
                        + ramp * amp * 2 * math.pi * f * np.cos(ph) * (t < self.duration))
        return z, zd

    def obstacle_velocity(self, t: Array) -> Array:
        return np.zeros((np.asarray(t).size, 4))

    def obstacle_rate(self, t: Array, interval: float) -> Array:
        return np.zeros((np.asarray(t).size, 4))
