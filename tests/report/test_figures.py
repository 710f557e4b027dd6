"""Every figure says what it shows (`ambujax.report.plots.figure_problems`): a title, axis
labels with units, a legend where several lines are drawn. The suite turns the `FigureWarning`
of `save_figure` into an error (pyproject.toml), so every figure a test writes is held to it;
here the check itself is checked, and the report's figures without a study of their own."""

import warnings
from types import SimpleNamespace

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import ambujax as aj  # noqa: E402
from ambujax.report import optimize as RO  # noqa: E402
from ambujax.report import plots  # noqa: E402


def test_a_figure_that_says_nothing_is_flagged(tmp_path):
    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 2], label="a")
    ax.plot([0, 1], [2, 1], label="b")
    ax.set_xlabel("time")
    problems = plots.figure_problems(fig)
    assert any("no title" in p for p in problems)
    assert any("'time' has no unit" in p for p in problems)
    assert any("no y label" in p for p in problems)
    assert any("2 labelled lines and no legend" in p for p in problems)
    with pytest.warns(plots.FigureWarning, match="no title"):
        with warnings.catch_warnings():
            warnings.simplefilter("always")
            plots.save_figure(fig, tmp_path / "bad.png")
    assert (tmp_path / "bad.png").read_bytes()[:4] == b"\x89PNG"  # written all the same


def test_a_figure_that_says_what_it_shows_passes():
    fig, ax = plt.subplots(2, 2, sharex=True)
    for a in ax.ravel():
        a.plot([0, 1], [1, 2], label="design")
        a.plot([0, 1], [2, 1], label="limit")
    fig.suptitle("rides")
    ax[1, 0].set_xlabel("time (s)")
    ax[1, 1].set_xlabel("time (s)")
    ax[0, 0].set_ylabel("stroke (mm)")  # the row's other axes borrow it
    ax[1, 0].set_ylabel("force (N)")
    fig.legend()
    assert plots.figure_problems(fig) == []
    plt.close(fig)
    fig, ax = plt.subplots()  # a categorical axis needs a label, no unit
    ax.barh([0, 1], [0.5, -0.2])
    ax.set_yticks([0, 1], ["body.mass", "tyres.k_rear"])
    ax.set_ylabel("parameter")
    ax.set_xlabel("elasticity (-)")
    ax.set_title("tornado")
    assert plots.figure_problems(fig) == []
    plt.close(fig)


def test_the_library_figures_pass(tmp_path):
    n = 100  # a ride's fields as plot_trajectory reads them (no simulation needed here)
    t = np.linspace(0.0, 1.0, n)
    traj = SimpleNamespace(t=t, patient_disp=np.zeros((n, 2)), body_disp=np.zeros(n),
                           road=np.zeros((n, 4)), pelvis_acc=np.sin(t), pelvis_wk=np.sin(t),
                           stroke=np.zeros((n, 4)), force=np.zeros((n, 4)))
    plots.plot_trajectory(traj, tmp_path / "t.png", title="a ride")  # FigureWarning = error
    plots.plot_transmissibility(aj.Params(), tmp_path / "tr.png", f_hz=np.logspace(0, 1, 10))
    hist = [{"iteration": i, "accepted": True, "feasible": i > 2, "objective": 1.0 / (i + 1),
             "worst_margin": 0.002 * i} for i in range(6)]
    fig = RO.convergence_figure(hist, margin=0.01)
    assert plots.figure_problems(fig) == []
    plt.close(fig)
