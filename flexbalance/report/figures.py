"""Figures (PNG, matplotlib with the non-interactive Agg backend)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .files import write_atomic  # noqa: E402


def save_figure(fig, path, dpi=110):
    """Save a figure as PNG atomically and close it."""
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    write_atomic(path, buf.getvalue())


def plot_time_series(result, path, title=""):
    """Angle (ideal and measured IMU, rigid), rate, acceleration and torque of one run."""
    t = result.t
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    ax = axes[0]
    ax.plot(t, np.degrees(result.y[..., 0]), lw=0.6, color="0.6", label="φ_m measured")
    ax.plot(t, np.degrees(result.y_ideal[..., 0]), lw=1.2, label="φ_m ideal")
    ax.plot(t, np.degrees(result.phi), lw=1.0, ls="--", label="φ rigid")
    ax.plot(t, np.degrees(result.reference[:, 0]), lw=1.0, color="k", ls=":", label="φ_des")
    ax.set_ylabel("angle [deg]")
    ax.legend(loc="best", fontsize=8)
    axes[1].plot(t, np.degrees(result.y[..., 1]), lw=0.6, color="0.6", label="measured")
    axes[1].plot(t, np.degrees(result.y_ideal[..., 1]), lw=1.0, label="ideal")
    axes[1].set_ylabel("rate [deg/s]")
    axes[1].legend(loc="best", fontsize=8)
    axes[2].plot(t, result.y[..., 2], lw=0.6, color="0.6", label="measured")
    axes[2].plot(t, result.y_ideal[..., 2], lw=1.0, label="ideal")
    axes[2].set_ylabel("a_m [m/s²]")
    axes[2].legend(loc="best", fontsize=8)
    axes[3].plot(t, result.u, lw=1.0, label="u requested")
    axes[3].plot(t, result.tau, lw=1.0, label="τ delivered")
    if np.any(result.disturbance):
        axes[3].plot(t, result.disturbance, lw=1.0, color="k", ls=":", label="d")
    axes[3].set_ylabel("torque [N·m]")
    axes[3].set_xlabel("time [s]")
    axes[3].legend(loc="best", fontsize=8)
    for a in axes:
        a.grid(True, alpha=0.3)
    fig.suptitle(title)
    save_figure(fig, path)
