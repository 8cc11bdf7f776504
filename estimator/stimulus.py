"""The project's one random-road generator, and the benchmarks' input built on it.

A random road is a random-phase sum of sinusoids with a prescribed one-sided PSD, synthesised
by inverse FFT on a regular grid (in space for the simulated world's ISO 8608 and eq. 7 tracks,
in time for the bench and bus-test streams): :func:`random_spectrum` draws the coefficients,
:func:`spectrum_profile` gives the height and its exact (spectral) derivative,
:func:`random_profile` both for one PSD. It lives here, in the lowest layer that uses it: the
benchmarks (``vdyn bench`` sections "estimator" and "fmu": :func:`random_road`), the bus tests'
stream (``vdyn.gateway.synthetic``: :func:`road_velocity`) and the simulated world
(``vdyn.hil.roads``, which adds the ISO 8608 / eq. 7 spectra and the left/right coherence).

:func:`random_road`: four quarter cars (:mod:`~vdyn.estimator.quarter_car`, RK4 one step per
sample), each on its own random road (obstacle velocity xd_o of eq. 12 from
:func:`road_velocity`), give the measurements y = [acc_b, acc_w, z_d] (eq. 11) plus white
sensor noise of the paper's R (paper section 5's kind of run, not its measured roads).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from vdyn.estimator import quarter_car as qc
from vdyn.estimator.model import rk4_step
from vdyn.estimator.params import VehicleParams

SENSOR_STD = (0.3, 0.2, 0.001)  # acc_b m/s^2, acc_w m/s^2, z_d m (the default R)
ROAD_BAND = (0.5, 12.0)  # Hz: the body and wheel modes
ROAD_GRID = 1e-3  # s, time grid of the road velocity (interpolated in between)
ROAD_FADE = 0.5  # s, the road fades in from rest


def random_spectrum(psd: np.ndarray, rng: np.random.Generator, size: int,
                    dx: float) -> np.ndarray:
    """rfft coefficients of a random-phase sum of sinusoids with the one-sided PSD values
    ``psd`` at the FFT frequencies of ``size`` points ``dx`` apart: amplitude
    A_k = sqrt(2 G(n_k) dn), phase uniform in [0, 2 pi)."""
    dn = 1.0 / (size * dx)
    amp = np.sqrt(2.0 * psd * dn)
    phase = rng.uniform(0.0, 2.0 * math.pi, amp.shape)
    return 0.5 * size * amp * np.exp(1j * phase)


def spectrum_profile(spec: np.ndarray, n_k: np.ndarray,
                     size: int) -> tuple[np.ndarray, np.ndarray]:
    """Height and its exact (spectral) derivative from rfft coefficients at frequencies n_k."""
    return (np.fft.irfft(spec, n=size), np.fft.irfft(spec * (2j * math.pi * n_k), n=size))


def grid_size(length: float, dx: float) -> int:
    """Points of a synthesis grid covering ``length`` (a power of two, at least 1024)."""
    n = int(math.ceil(length / dx)) + 1
    return 1 << max(10, (n - 1).bit_length())


def random_profile(psd: Callable[[np.ndarray], np.ndarray], band: tuple[float, float],
                   rng: np.random.Generator, length: float,
                   dx: float) -> tuple[np.ndarray, np.ndarray]:
    """Height and derivative of one random profile over ``length`` (``dx`` apart, from 0) with
    the one-sided PSD ``psd(n)`` inside ``band`` (zero outside)."""
    size = grid_size(length, dx)
    n_k = np.fft.rfftfreq(size, dx)
    inside = (n_k >= band[0]) & (n_k <= band[1])
    g = np.where(inside, psd(np.where(inside, n_k, 1.0)), 0.0)
    return spectrum_profile(random_spectrum(g, rng, size, dx), n_k, size)


def road_velocity(rng: np.random.Generator, duration: float, amplitude: float = 0.01,
                  band: tuple[float, float] = ROAD_BAND, fade: float = ROAD_FADE
                  ) -> Callable[[np.ndarray], np.ndarray]:
    """A random road as seen by a wheel in time: the vertical velocity (m/s) at times t in
    [0, duration] (flat before 0), fading in from rest over ``fade`` s. Road height PSD
    G(f) = 0.22 amplitude^2 / f (m^2/Hz) in ``band``: the velocity grows with frequency, the
    car's body and wheel modes are both excited."""
    _, vel = random_profile(lambda f: 0.2157 * amplitude**2 / f, band, rng,
                            max(duration, 0.0) + 1.0, ROAD_GRID)
    grid = ROAD_GRID * np.arange(vel.size)

    def velocity(t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        return np.interp(t, grid, vel, left=0.0) * np.clip(t / fade, 0.0, 1.0)

    return velocity


def random_road(p: VehicleParams, n: int, speed: float, seed: int,
                sample_time: float = 0.004) -> tuple[np.ndarray, np.ndarray]:
    """y (n, 4, 3) and xd_o (n, 4) of four corners with parameters ``p`` at ``speed`` (m/s),
    each on its own random road (seeded: the same ``seed``, the same run)."""
    rng = np.random.default_rng(seed)
    t = sample_time * np.arange(n)
    us = np.stack([road_velocity(rng, t[-1] if n else 0.0)(t) for _ in range(4)], axis=1)
    x = np.zeros((4, 5))
    ys = np.empty((n, 4, 3))
    for k in range(n):
        for c in range(4):
            x[c] = rk4_step(x[c], speed, us[k, c], p, sample_time)
            ys[k, c] = qc.measurements(x[c], speed, us[k, c], p)
    ys += rng.normal(0.0, 1.0, ys.shape) * np.array(SENSOR_STD)
    return ys, us


__all__ = ["ROAD_BAND", "SENSOR_STD", "grid_size", "random_profile", "random_road",
           "random_spectrum", "road_velocity", "spectrum_profile"]
