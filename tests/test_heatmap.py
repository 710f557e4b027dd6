"""The sweep heat maps (`ambujax.report.heatmap.plot_heatmap`) are readable: tick labels never
overlap, the legend lies outside the data area, only the infeasible side is hatched, and every
figure has a title, axis labels with units and a legend.

The data sets are synthetic (no simulation): a grid or a Latin hypercube over a skyhook gain and
a motor peak force, with margins whose sign is known in closed form, so that which points are
infeasible is known without reading the plotting code.
"""
import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import xarray as xr  # noqa: E402

from ambujax.report.heatmap import plot_heatmap  # noqa: E402
from ambujax.simulation import STATUS_DIVERGED, STATUS_OK  # noqa: E402

GAIN, FORCE = "skyhook.gain", "motor.peak_force"
_AXIS_ATTRS = {GAIN: {"units": "N s/m", "long_name": "skyhook damping per AVI unit"},
               FORCE: {"units": "N", "long_name": "motor peak force"}}


def _fields(g, f):
    """Metric and margins at gains `g` (N s/m) and peak forces `f` (N): the force margin is
    negative where 0.2 g > f, the stroke margin where g < 1500 N s/m."""
    return {"a_w": 0.3 / (1.0 + g / 3000.0) + 1e-5 * (3000.0 - f),
            "margin_force": 1.0 - 0.2 * g / f,
            "margin_stroke": 1.0 - 3000.0 / (g + 1500.0),
            "margin_speed": 1.0 - g / 1e6}


_VAR_ATTRS = {"a_w": ("m/s^2", "Wk-weighted r.m.s. acceleration at the pelvis"),
              "margin_force": ("1", "force margin"), "margin_stroke": ("1", "stroke margin"),
              "margin_speed": ("1", "speed margin")}
_ATTRS = {"controller": "skyhook", "road": "watt", "speed": 20 / 3.6, "load": "table5",
          "road_random": 0}


def _grid(gains, forces, failed=()):
    """A grid sweep over `gains` x `forces`; `failed` lists (i_gain, i_force) marked diverged."""
    g, f = np.meshgrid(gains, forces, indexing="ij")
    dims = (GAIN, FORCE)
    status = np.full(g.shape, STATUS_OK, np.int32)
    for i, j in failed:
        status[i, j] = STATUS_DIVERGED
    data = {k: (dims, v, {"units": _VAR_ATTRS[k][0], "long_name": _VAR_ATTRS[k][1]})
            for k, v in _fields(g, f).items()}
    data["status"] = (dims, status, {"units": "1"})
    coords = {GAIN: (GAIN, gains, _AXIS_ATTRS[GAIN]), FORCE: (FORCE, forces, _AXIS_ATTRS[FORCE])}
    return xr.Dataset(data, coords=coords, attrs=_ATTRS)


def _lhs(n=40, seed=0):
    rng = np.random.default_rng(seed)
    g = np.exp(rng.uniform(np.log(300.0), np.log(20000.0), n))
    f = rng.uniform(500.0, 3000.0, n)
    data = {k: ("sample", v, {"units": _VAR_ATTRS[k][0], "long_name": _VAR_ATTRS[k][1]})
            for k, v in _fields(g, f).items()}
    status = np.full(n, STATUS_OK, np.int32)
    status[:2] = STATUS_DIVERGED
    data["status"] = ("sample", status, {"units": "1"})
    coords = {"sample": np.arange(n), GAIN: ("sample", g, _AXIS_ATTRS[GAIN]),
              FORCE: ("sample", f, _AXIS_ATTRS[FORCE])}
    return xr.Dataset(data, coords=coords, attrs=_ATTRS)


def _label_boxes(fig, axis):
    """Window boxes of the non-empty major tick labels drawn inside the axis' view."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    lo, hi = sorted(axis.get_view_interval())
    boxes = []
    for loc, tick in zip(axis.get_majorticklocs(), axis.get_major_ticks()):
        if lo <= loc <= hi and tick.label1.get_visible() and tick.label1.get_text():
            boxes.append(tick.label1.get_window_extent(renderer))
    return boxes


def _overlapping_pairs(boxes):
    return [(i, j) for i in range(len(boxes)) for j in range(i + 1, len(boxes))
            if boxes[i].overlaps(boxes[j])]


# Axes spans that, with matplotlib's default log labels, put minor labels (2x10^2, 3x10^2, ...)
# on top of one another, and dense linear grids of long numbers.
_SPANS = [np.geomspace(300.0, 5000.0, 25), np.geomspace(1500.0, 40000.0, 30),
          np.geomspace(20.0, 2e5, 40), np.linspace(123456.0, 987654.0, 60),
          np.linspace(1500.0, 1600.0, 41)]


@pytest.mark.parametrize("gains", _SPANS, ids=["log-1.2dec", "log-1.4dec", "log-4dec",
                                                "lin-long-numbers", "lin-narrow"])
def test_tick_labels_never_overlap(gains):
    ds = _grid(gains, np.linspace(500.0, 3000.0, 35))
    fig = plot_heatmap(ds, "a_w", GAIN, FORCE)
    ax = fig.axes[0]
    for axis in (ax.xaxis, ax.yaxis):
        boxes = _label_boxes(fig, axis)
        assert len(boxes) >= 2, "an axis needs at least two labelled ticks to be read"
        assert len(boxes) < len(gains) / 2, "one label per grid value is not thinned"
        assert not _overlapping_pairs(boxes)
    plt.close(fig)


def test_legend_outside_the_data_area_grid_and_lhs():
    for ds in (_grid(np.geomspace(300.0, 20000.0, 20), np.linspace(500.0, 3000.0, 12),
                     failed=[(19, 0)]), _lhs()):
        fig = plot_heatmap(ds, "a_w", GAIN, FORCE)
        ax = fig.axes[0]
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        legend = ax.get_legend()
        assert legend is not None
        labels = [t.get_text() for t in legend.get_texts()]
        assert any("limit" in s for s in labels) and any("failed" in s for s in labels)
        assert not legend.get_window_extent(renderer).overlaps(ax.get_window_extent(renderer))
        # Nor over the tick labels and the axis label.
        xlab = ax.xaxis.get_tightbbox(renderer)
        assert not legend.get_window_extent(renderer).overlaps(xlab)
        plt.close(fig)


def _hatch(coll) -> str:
    """The hatch of a collection (a filled contour set keeps one per level in `hatches`)."""
    return coll.get_hatch() or "".join(h or "" for h in getattr(coll, "hatches", ()))


def test_only_the_infeasible_side_is_hatched():
    gains = np.geomspace(300.0, 20000.0, 24)
    forces = np.linspace(500.0, 3000.0, 14)
    ds = _grid(gains, forces, failed=[(23, 0), (23, 1)])
    fig = plot_heatmap(ds, "a_w", GAIN, FORCE)
    ax = fig.axes[0]
    g, f = np.meshgrid(gains, forces, indexing="ij")
    # Infeasible from the closed forms above: force margin (0.2 g > f) or stroke (g < 1500).
    infeasible = (0.2 * g > f) | (g < 1500.0)
    assert 0.2 < infeasible.mean() < 0.8  # both sides present
    hatched = [c for c in ax.collections if "/" in _hatch(c)]
    patches = [p for p in ax.patches if "/" in (p.get_hatch() or "")]
    assert hatched and not patches
    points = np.column_stack([g.ravel(), f.ravel()])
    inside = np.zeros(len(points), bool)
    for coll in hatched:
        for path in coll.get_paths():
            inside |= path.contains_points(points)  # contour paths are in data coordinates
    failed = np.zeros(g.shape, bool)
    failed[23, :2] = True
    ok = ~failed.ravel()
    np.testing.assert_array_equal(inside[ok], infeasible.ravel()[ok])
    plt.close(fig)


def test_title_axis_labels_with_units_and_colorbar():
    fig = plot_heatmap(_grid(np.linspace(1000.0, 4000.0, 4), np.linspace(1000.0, 3000.0, 3)),
                       "a_w", GAIN, FORCE)
    ax, cax = fig.axes[0], fig.axes[1]
    assert "skyhook" in ax.get_title() and "20 km/h" in ax.get_title()
    assert ax.get_xlabel() == "skyhook damping per AVI unit (N s/m)"
    assert ax.get_ylabel() == "motor peak force (N)"
    assert cax.get_ylabel().endswith("(m/s^2)")
    plt.close(fig)
    # A dimensionless metric or axis still says so: (-).
    fig = plot_heatmap(_grid(np.linspace(1000.0, 4000.0, 4), np.linspace(1000.0, 3000.0, 3)),
                       "margin_force", GAIN, FORCE)
    assert fig.axes[1].get_ylabel() == "force margin (-)"
    plt.close(fig)


def test_figure_has_what_a_reader_needs():
    from ambujax.report import plots

    if not hasattr(plots, "figure_problems"):
        pytest.skip("ambujax.report.plots.figure_problems is not available")
    for ds in (_grid(np.geomspace(300.0, 20000.0, 20), np.linspace(500.0, 3000.0, 12),
                     failed=[(19, 0)]), _lhs()):
        fig = plot_heatmap(ds, "a_w", GAIN, FORCE)
        assert plots.figure_problems(fig) == []
        plt.close(fig)

