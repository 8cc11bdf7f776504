"""PNG plots of ``vdyn eval --plots DIR``, like the paper's Figures 5 and 6 (estimate vs truth).

- ``fig5_sweep_tire_force.png``: tire force on the four-post sine sweep, EKF_opt and SR-UKF_opt
  against the truth (front-left corner), the whole sweep and a zoom near the wheel-hop mode;
- ``fig6_obstacle.png``: body velocity, wheel velocity and tire force during the obstacle
  crossing, SR-UKF and SR-UKF_xo setup 3 against the truth (front-left corner);
- ``table2_road.png``: the stochastic-road estimates of SR-UKF_opt (all three signals).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from vdyn.extras import require

CORNER = 0  # FL


def pyplot() -> Any:
    """matplotlib's pyplot on the file-only Agg backend (the "plots" extra)."""
    matplotlib = require("matplotlib", "vdyn eval --plots")
    matplotlib.use("Agg")
    return require("matplotlib.pyplot", "vdyn eval --plots")


def _fig5(plt: Any, path: Path, keep: dict) -> Path:
    fig, axes = plt.subplots(2, 1, figsize=(10, 6.5))
    _, _, sweep, ekf = keep["EKF_opt"]
    _, _, _, srukf = keep["SRUKF_opt"]
    t = sweep.t
    zoom = (t > t[-1] * 0.80) & (t < t[-1] * 0.83)
    for ax, sel, title in ((axes[0], slice(None), "sine sweep"), (axes[1], zoom, "zoom")):
        ax.plot(t[sel], sweep.truth.tire_force[sel, CORNER], "k", lw=1.2, label="truth (plant)")
        ax.plot(t[sel], ekf.tire_force[sel, CORNER], "C1", lw=0.8, label="EKF_opt")
        ax.plot(t[sel], srukf.tire_force[sel, CORNER], "C0", lw=0.8, label="SR-UKF_opt")
        ax.set_ylabel("F_z FL / N")
        ax.set_title(f"Four-post rig {title}")
        ax.grid(alpha=0.3)
    axes[1].set_xlabel("t / s")
    axes[0].legend(loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _fig6(plt: Any, path: Path, keep: dict) -> Path:
    run, plain = keep["SRUKF"]
    run3, xo3 = keep["SRUKF_xo_3"]
    t = run.t
    sel = (t > 1.5) & (t < 12.0)
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for ax, key, label in zip(axes, ("body_vel", "wheel_vel", "tire_force"),
                              ("ẋ_b / (m/s)", "ẋ_w / (m/s)", "F_z / N"), strict=True):
        ax.plot(t[sel], run.truth[key][sel, CORNER], "k", lw=1.2, label="truth (plant)")
        ax.plot(t[sel], plain[key][sel, CORNER], "C1", lw=0.8, label="SR-UKF")
        ax.plot(t[sel], xo3[key][sel, CORNER], "C0", lw=0.8, label="SR-UKF_xo setup 3")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    title = "Obstacle crossing (bump, pothole, curb up, curb down), front left"
    return _finish(plt, fig, axes, title, path)


def _road(plt: Any, path: Path, keep: dict) -> Path:
    road, est, _, _ = keep["SRUKF_opt"]
    t = road.t
    sel = (t > 10.0) & (t < 14.0)
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for ax, key in zip(axes, ("body_vel", "wheel_vel", "tire_force"), strict=True):
        ax.plot(t[sel], road.truth[key][sel, CORNER], "k", lw=1.2, label="truth (plant)")
        ax.plot(t[sel], est[key][sel, CORNER], "C0", lw=0.8, label="SR-UKF_opt")
        ax.set_ylabel(key)
        ax.grid(alpha=0.3)
    return _finish(plt, fig, axes, f"Stochastic road {road.scenario.name}, front left", path)


def _finish(plt: Any, fig: Any, axes: Any, title: str, path: Path) -> Path:
    """Title, legend, time axis; save the figure to ``path`` and close it."""
    axes[0].set_title(title)
    axes[0].legend(loc="upper right")
    axes[-1].set_xlabel("t / s")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_all(directory: Path, keep: dict) -> list[Path]:
    """Write the three figures into ``directory`` (created); returns their paths."""
    plt = pyplot()
    directory.mkdir(parents=True, exist_ok=True)
    return [_fig5(plt, directory / "fig5_sweep_tire_force.png", keep),
            _fig6(plt, directory / "fig6_obstacle.png", keep),
            _road(plt, directory / "table2_road.png", keep)]
