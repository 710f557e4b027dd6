"""Figures: ride trajectories (as the paper's Figs. 6, 7, 10, 11) and transmissibility."""

from __future__ import annotations

import io as _io
import re
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..io import atomic_write_bytes  # noqa: E402


class FigureWarning(UserWarning):
    """A figure that does not say what it shows (`figure_problems`); the test suite makes it
    an error, so every figure a test writes is checked."""


_UNIT = re.compile(r"\([^()]*\S[^()]*\)")


def _categorical(axis) -> bool:
    """Whether `axis` names categories (its tick labels are words, not numbers): no unit."""
    texts = [t.get_text().replace("−", "-") for t in axis.get_ticklabels()]
    words = [t for t in texts if t.strip()]

    def numeric(t):
        try:
            float(t)
            return True
        except ValueError:
            return False

    return bool(words) and not all(numeric(t) for t in words)


def _labelled_lines(ax) -> int:
    return sum(1 for line in ax.get_lines() if not line.get_label().startswith("_"))


def figure_problems(fig) -> list[str]:
    """What a reader would miss in `fig`: each axes that shows data needs a title (its own, one
    above it in its column, or the figure's), an x and a y label with a unit in parentheses
    (``"time (s)"``, ``"transmissibility (-)"``; an axes may borrow the label of the axes in its
    column (x) or row (y) that carries it), and a legend (its own or the figure's) where it
    draws several labelled lines. An axis whose ticks name categories (parameters, cases) needs
    a label but no unit. Returns one line per problem (empty: none)."""
    axes = [ax for ax in fig.get_axes() if ax.get_visible() and ax.has_data()
            and ax.get_label() != "<colorbar>"]
    suptitle = fig._suptitle.get_text() if getattr(fig, "_suptitle", None) else ""
    figure_legend = bool(fig.legends)

    def spec(ax):
        ss = ax.get_subplotspec()
        return None if ss is None else (ss.rowspan, ss.colspan)

    problems = []
    for k, ax in enumerate(axes):
        name = f"axes {k + 1}" + (f" ({ax.get_title()!r})" if ax.get_title() else "")
        sp = spec(ax)
        col = [a for a in axes if sp and spec(a) and spec(a)[1] == sp[1]]
        row = [a for a in axes if sp and spec(a) and spec(a)[0] == sp[0]]
        if not (ax.get_title() or suptitle or any(a.get_title() for a in col)):
            problems.append(f"{name}: no title")
        xl = ax.get_xlabel() or next((a.get_xlabel() for a in col if a.get_xlabel()), "")
        yl = ax.get_ylabel() or next((a.get_ylabel() for a in row if a.get_ylabel()), "")
        for axis, label, obj in (("x", xl, ax.xaxis), ("y", yl, ax.yaxis)):
            if not label:
                problems.append(f"{name}: no {axis} label")
            elif not _UNIT.search(label) and not _categorical(obj):
                problems.append(f"{name}: the {axis} label {label!r} has no unit in "
                                "parentheses")
        if _labelled_lines(ax) > 1 and ax.get_legend() is None and not figure_legend:
            problems.append(f"{name}: {_labelled_lines(ax)} labelled lines and no legend")
    return problems


def save_figure(fig, path) -> Path:
    """Write `fig` as a PNG (110 dpi) to `path` atomically, close it and return the path. A
    figure with `figure_problems` is written all the same, with a `FigureWarning` naming
    them."""
    problems = figure_problems(fig)
    if problems:
        warnings.warn(f"figure {Path(path).name}: " + "; ".join(problems), FigureWarning,
                      stacklevel=2)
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
    ax[3].legend(loc="upper right", fontsize=8, ncol=4)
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
