"""Figures: ride trajectories (as the paper's Figs. 6, 7, 10, 11) and transmissibility."""

from __future__ import annotations

import io as _io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..io import atomic_write_bytes  # noqa: E402


def save_figure(fig, path) -> Path:
    """Write `fig` as a PNG (110 dpi) to `path` atomically, close it and return the path."""
    buf = _io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def plot_trajectory(traj, path, title=""):
    """Four panels against time: (a) vertical displacement of the patient and the body, (b)
    vertical acceleration at the patient (raw and Wk-weighted), (c) AVI strokes, (d) motor
    forces. Written atomically as PNG."""
    t = np.asarray(traj.t)
    fig, ax = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    ax[0].plot(t, 1e3 * np.asarray(traj.patient_disp[:, 0]), label="patient (pelvis)")
    ax[0].plot(t, 1e3 * np.asarray(traj.body_disp), label="body CG", alpha=0.7)
    ax[0].plot(t, 1e3 * np.asarray(traj.road[:, 0]), "k:", label="road, front left", lw=0.8)
    ax[0].set_ylabel("displacement (mm)")
    ax[0].legend(loc="upper right", fontsize=8)
    ax[1].plot(t, np.asarray(traj.pelvis_acc), label="pelvis, unweighted")
    ax[1].plot(t, np.asarray(traj.pelvis_wk), label="pelvis, Wk-weighted", alpha=0.8)
    ax[1].set_ylabel("acceleration (m/s²)")
    ax[1].legend(loc="upper right", fontsize=8)
    names = ("FL", "FR", "RL", "RR")
    for i in range(4):
        ax[2].plot(t, 1e3 * np.asarray(traj.stroke[:, i]), label=names[i])
        ax[3].plot(t, np.asarray(traj.force[:, i]), label=names[i])
    ax[2].set_ylabel("AVI stroke (mm)")
    ax[3].set_ylabel("motor force (N)")
    ax[2].legend(loc="upper right", fontsize=8, ncol=4)
    ax[3].set_xlabel("time (s)")
    for a in ax:
        a.grid(alpha=0.3)
    if title:
        ax[0].set_title(title)
    return save_figure(fig, path)


def plot_transmissibility(params, path, *, config="isolated", speed=20 / 3.6,
                          f_hz=None, compare_nonisolated=True):
    """Road-to-pelvis transmissibility (and its Wk-weighted version) with the Wk curve."""
    from .. import comfort, modes

    f = np.logspace(-1, np.log10(80.0), 400) if f_hz is None else np.asarray(f_hz)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    configs = [config]
    if compare_nonisolated and config == "isolated":
        configs = ["nonisolated", "isolated"]
    for c in configs:
        tr = np.asarray(modes.transmissibility(params, f, config=c, speed=speed))
        ax.loglog(f, tr, label=f"{c}: |z_pelvis / z_road|")
        trw = np.asarray(modes.transmissibility(params, f, config=c, speed=speed,
                                                weighting="Wk"))
        ax.loglog(f, trw, "--", label=f"{c}: Wk-weighted")
    ax.loglog(f, np.abs(np.asarray(comfort.weighting_response("Wk", f))), "k:", label="|Wk|")
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("transmissibility (-)")
    ax.set_title(f"road to patient at {3.6 * float(speed):g} km/h (rear axle delayed)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_ylim(1e-4, 1e2)
    return save_figure(fig, path)
