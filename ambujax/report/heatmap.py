"""Heat maps of a sweep: a metric over two axes, with the constraint boundaries drawn."""

from __future__ import annotations

import numpy as np

from ..design import CONSTRAINTS
from ..simulation import STATUS_OK

_LABEL = {c.margin: c.label for c in CONSTRAINTS}


_MARGIN_STYLE = {"margin_force": ("tab:red", "-"), "margin_stroke": ("cyan", "--"),
                 "margin_speed": ("tab:orange", "-."), "margin_rms_force": ("magenta", ":")}


_VEIL = (1.0, 1.0, 1.0, 0.6)
"""Colour of the hatch over the infeasible region: half-transparent white, thin and sparse."""


def _style_hatch(cs, color) -> None:
    """Hatch `cs` (a filled contour set) in `color` with thin lines and no outline."""
    if hasattr(cs, "set_hatchcolor"):  # matplotlib >= 3.10
        cs.set_hatchcolor(color)
    else:
        cs.set_edgecolor(color)
    cs.set_linewidth(0)
    if hasattr(cs, "set_hatch_linewidth"):
        cs.set_hatch_linewidth(0.6)


def _plain(v, pos=None) -> str:
    """A tick label: plain digits between 0.001 and 10⁶, else a power of ten."""
    if v == 0:
        return "0"
    if 1e-3 <= abs(v) < 1e6:
        return f"{v:g}"
    mant, exp = f"{v:.0e}".split("e")
    power = f"10^{{{int(exp)}}}"
    return f"${power}$" if mant == "1" else f"${mant}\\times{power}$"


def _locate(axis, log: bool) -> None:
    """Major ticks from a locator, never one per grid value: `MaxNLocator` (at most 6 intervals,
    1-2-2.5-5 steps) on a linear axis; on a log axis decades, subdivided 1-2-5 below 1.5 decades,
    1-3 below 3, every digit below 0.7, with unlabelled minor ticks."""
    from matplotlib import ticker

    if not log:
        axis.set_major_locator(ticker.MaxNLocator(nbins=6, steps=[1, 2, 2.5, 5, 10]))
        return
    ax = axis.axes
    lo, hi = sorted(ax.get_xlim() if axis is ax.xaxis else ax.get_ylim())
    decades = np.log10(hi / lo)
    subs = (np.arange(1.0, 10.0) if decades <= 0.7 else (1.0, 2.0, 5.0) if decades <= 1.5
            else (1.0, 3.0) if decades <= 3 else (1.0,))
    axis.set_major_locator(ticker.LogLocator(base=10.0, subs=subs, numticks=12))
    axis.set_major_formatter(ticker.FuncFormatter(_plain))
    axis.set_minor_locator(ticker.LogLocator(base=10.0, subs="auto", numticks=12))
    axis.set_minor_formatter(ticker.NullFormatter())


def _shown_labels(axis, renderer) -> list:
    """(location, window bbox) of the labelled major ticks inside the axis' view."""
    lo, hi = sorted(axis.get_view_interval())
    tol = 1e-9 * (hi - lo)
    locs = axis.get_majorticklocs()
    out = []
    for loc, tick in zip(locs, axis.get_major_ticks(len(locs))):
        lab = tick.label1
        if lo - tol <= loc <= hi + tol and lab.get_visible() and lab.get_text():
            out.append((loc, lab.get_window_extent(renderer)))
    return out


def tick_labels_overlap(fig, axis, pad: float = 1.0) -> bool:
    """Whether any two labelled major ticks of `axis` overlap once `fig` is drawn (their window
    boxes, each grown by `pad` pixels)."""
    fig.canvas.draw()
    boxes = [b.padded(pad) for _, b in _shown_labels(axis, fig.canvas.get_renderer())]
    return any(boxes[i].overlaps(boxes[j]) for i in range(len(boxes))
               for j in range(i + 1, len(boxes)))


def _declutter(fig, axis, rotate: bool) -> None:
    """Make the tick labels of `axis` free of overlaps: rotate them by 30° first (`rotate`),
    then keep every other labelled tick until no two overlap."""
    from matplotlib import ticker

    rotated = False
    for _ in range(8):
        if not tick_labels_overlap(fig, axis):
            return
        if rotate and not rotated:
            axis.set_tick_params(labelrotation=30)
            for lab in axis.get_majorticklabels():
                lab.set_horizontalalignment("right")
                lab.set_rotation_mode("anchor")
            rotated = True
            continue
        locs = [loc for loc, _ in _shown_labels(axis, fig.canvas.get_renderer())]
        if len(locs) <= 2:
            axis.set_major_locator(ticker.FixedLocator(locs[:1]))
            return
        axis.set_major_locator(ticker.FixedLocator(locs[::2]))


def _legend_below(fig, ax, handles) -> None:
    """The legend centred under `ax`, just below its tick and axis labels (outside the data)."""
    fig.canvas.draw()
    below = ax.get_tightbbox(fig.canvas.get_renderer()).y0
    y = ax.transAxes.inverted().transform((0.0, below))[1]
    ax.legend(handles=handles, fontsize=8, loc="upper center", bbox_to_anchor=(0.5, y - 0.01),
              ncol=2 if len(handles) > 1 else 1, framealpha=0.9)


def _label(da) -> str:
    """An axis label: the long name and the units in parentheses, ``(-)`` when dimensionless."""
    unit = da.attrs.get("units", "")
    long = da.attrs.get("long_name", da.name)
    return f"{long} ({'-' if unit in ('', '1', '-') else unit})"


def _edges(c: np.ndarray, log: bool) -> np.ndarray:
    c = np.asarray(c, float)
    if c.size == 1:
        return np.array([c[0] * 0.9, c[0] * 1.1]) if log else np.array([c[0] - 0.5, c[0] + 0.5])
    t = np.log(c) if log else c
    mid = 0.5 * (t[1:] + t[:-1])
    e = np.concatenate([[2 * t[0] - mid[0]], mid, [2 * t[-1] - mid[-1]]])
    return np.exp(e) if log else e


def _auto_log(c) -> bool:
    c = np.asarray(c, float)
    return bool(np.all(c > 0) and c.max() / c.min() >= 10)


def plot_heatmap(ds, var: str, x: str, y: str, *, margins=None, select: dict | None = None,
                 path=None, ax=None, title: str | None = None, xlog: bool | None = None,
                 ylog: bool | None = None, cmap: str = "viridis", shade_infeasible: bool = True):
    """A heat map of `var` over the axes `x` and `y` of a sweep, with the constraint boundaries.

    What is drawn:

    - the metric: one coloured cell per grid point (a grid sweep), or one coloured marker per
      point (a Latin hypercube, dimension ``sample``), with a colour bar labelled with its name
      and units;
    - each margin in `margins` (default: force, stroke and speed, and on random roads the r.m.s.
      force too) as the contour where it crosses zero (a Latin hypercube's from a
      triangulation), one colour and line style per limit;
    - on a grid, with `shade_infeasible`, the infeasible side only: the region where the
      smallest of those margins is negative (the envelope of the contours above) is shaded by
      one sparse, thin, half-transparent white hatch, so that the colours stay readable even
      when most of the grid violates a limit;
    - failed points (``status`` not ok): grid cells left blank with a dark ``xx`` hatch and an
      ``x`` marker, scattered points as an ``x``.

    The legend (contours, shading, failures) sits below the axes, outside the data area. Tick
    labels come from matplotlib's locators (`MaxNLocator` on linear axes, decades with 1-2-5 or
    1-3 subdivisions on log axes, never one label per grid value); after drawing, labels that
    would still overlap are rotated and then thinned until none does. The title says the
    controller, road, speed and load unless `title` is given; axis labels carry the units.

    Other grid dimensions must be fixed with `select` (a dict for ``Dataset.sel``, nearest
    value). Axes spanning 10x or more of positive values are drawn on a log scale unless `xlog` /
    `ylog` say otherwise.

    **Returns:** the matplotlib `Figure`; with `path` it is also written (PNG, atomically) and
    closed.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    if var not in ds.data_vars:
        raise ValueError(f"plot_heatmap: {var!r} is not a variable of the sweep; choose one of "
                         f"{', '.join(ds.data_vars)}.")
    for a in (x, y):
        if a not in ds.coords:
            raise ValueError(f"plot_heatmap: {a!r} is not an axis of the sweep; its axes are "
                             f"{', '.join(c for c in ds.coords if c != 'sample')}.")
    if select:
        ds = ds.sel(select, method="nearest")
    if margins is None:
        margins = ["margin_force", "margin_stroke", "margin_speed"]
        if int(ds.attrs.get("road_random", 0)):
            margins.append("margin_rms_force")
    margins = [m for m in margins if m in ds.data_vars]
    if ax is None:
        fig, ax = plt.subplots(figsize=(7, 5.2))
    else:
        fig = ax.figure
    handles = []
    failed_all = np.asarray(ds["status"].values) != STATUS_OK
    lhs = "sample" in ds.dims
    if lhs:
        if set(ds[var].dims) != {"sample"}:
            raise ValueError("plot_heatmap: fix the other dimensions with select=.")
        xv, yv = np.asarray(ds[x].values, float), np.asarray(ds[y].values, float)
        xlog = _auto_log(xv) if xlog is None else xlog
        ylog = _auto_log(yv) if ylog is None else ylog
        z = np.asarray(ds[var].values, float)
        ok = ~failed_all & np.isfinite(z)
        sc = ax.scatter(xv[ok], yv[ok], c=z[ok], cmap=cmap, s=36, edgecolors="k",
                        linewidths=0.3)
        cb = fig.colorbar(sc, ax=ax)
        import matplotlib.tri as mtri

        tx, ty = (np.log(xv) if xlog else xv), (np.log(yv) if ylog else yv)
        for m in margins:
            mv = np.asarray(ds[m].values, float)
            good = np.isfinite(mv) & ~failed_all
            if good.sum() >= 3 and mv[good].min() < 0 < mv[good].max():
                # The zero contour is found in (log) axis coordinates on a scratch figure, then
                # drawn in data coordinates (so that it leaves the axis limits alone).
                scratch = plt.figure()
                try:
                    tri = mtri.Triangulation(tx[good], ty[good])
                    cs = scratch.add_subplot().tricontour(tri, mv[good], levels=[0.0])
                    segs = [np.asarray(seg) for seg in cs.allsegs[0]]
                except (ValueError, RuntimeError):
                    continue
                finally:
                    plt.close(scratch)
                color, ls = _MARGIN_STYLE.get(m, ("k", "-"))
                # Redraw in data coordinates (the triangulation is in log space when asked).
                for seg in segs:
                    sx = np.exp(seg[:, 0]) if xlog else seg[:, 0]
                    sy = np.exp(seg[:, 1]) if ylog else seg[:, 1]
                    ax.plot(sx, sy, color=color, ls=ls, lw=2)
                handles.append(Line2D([], [], color=color, ls=ls, lw=2,
                                      label=f"{_LABEL[m]} limit ({m} = 0)"))
        if failed_all.any():
            ax.plot(xv[failed_all], yv[failed_all], "kx", ms=8, mew=2)
            handles.append(Line2D([], [], color="k", marker="x", ls="", mew=2,
                                  label=f"failed ({int(failed_all.sum())})"))
    else:
        da = ds[var]
        extra = [d for d in da.dims if d not in (x, y)]
        if extra:
            raise ValueError(f"plot_heatmap: {var!r} also varies over {extra}; fix them with "
                             "select={name: value}.")
        if x not in da.dims or y not in da.dims:
            raise ValueError(f"plot_heatmap: {x!r} and {y!r} must be two axes of the grid.")
        xv, yv = np.asarray(ds[x].values, float), np.asarray(ds[y].values, float)
        xlog = _auto_log(xv) if xlog is None else xlog
        ylog = _auto_log(yv) if ylog is None else ylog
        z = np.asarray(da.transpose(y, x).values, float)
        failed = np.asarray(ds["status"].transpose(y, x).values) != STATUS_OK
        zm = np.ma.masked_where(failed | ~np.isfinite(z), z)
        mesh = ax.pcolormesh(_edges(xv, xlog), _edges(yv, ylog), zm, cmap=cmap, shading="flat")
        cb = fig.colorbar(mesh, ax=ax)
        xe, ye = _edges(xv, xlog), _edges(yv, ylog)
        # Contours on the cell centres padded out to the mesh's outer edges (the edge values
        # repeated), so that boundaries and shading cover the outer half-cells too.
        px = np.concatenate([xe[:1], xv, xe[-1:]])
        py = np.concatenate([ye[:1], yv, ye[-1:]])

        def padded(name):
            v = np.asarray(ds[name].transpose(y, x).values, float)
            v = np.where(failed, np.nan, v)
            return np.ma.masked_invalid(np.pad(v, 1, mode="edge"))

        if len(xv) >= 2 and len(yv) >= 2:
            for m in margins:
                mv = padded(m)
                if mv.count() and mv.min() < 0 < mv.max():
                    color, ls = _MARGIN_STYLE.get(m, ("k", "-"))
                    ax.contour(px, py, mv, levels=[0.0], colors=[color], linestyles=[ls],
                               linewidths=2)
                    handles.append(Line2D([], [], color=color, ls=ls, lw=2,
                                          label=f"{_LABEL[m]} limit ({m} = 0)"))
            if shade_infeasible and margins:
                worst = np.ma.min(np.ma.stack([padded(m) for m in margins]), axis=0)
                if worst.count() and worst.min() < 0:
                    n_bad = int(np.sum((worst[1:-1, 1:-1] < 0).filled(False)))
                    cs = ax.contourf(px, py, worst, levels=[float(worst.min()) - 1.0, 0.0],
                                     colors="none", hatches=["/"])
                    _style_hatch(cs, _VEIL)
                    handles.append(Patch(facecolor="0.45", hatch="/", edgecolor=_VEIL,
                                         lw=0, label=f"infeasible: a margin < 0 ({n_bad} of "
                                         f"{worst[1:-1, 1:-1].count()} points)"))
        from matplotlib.patches import Rectangle

        if failed.any():
            for j, i in zip(*np.nonzero(failed)):
                ax.add_patch(Rectangle((xe[i], ye[j]), xe[i + 1] - xe[i], ye[j + 1] - ye[j],
                                       fill=False, hatch="xx", edgecolor="0.3", lw=0))
            fy, fx = np.nonzero(failed)
            ax.plot(xv[fx], yv[fy], "kx", ms=8, mew=2)
            handles.append(Patch(fill=False, hatch="xx", edgecolor="0.3",
                                 label=f"failed ({int(failed.sum())})"))
    if xlog:
        ax.set_xscale("log")
    if ylog:
        ax.set_yscale("log")
    _locate(ax.xaxis, xlog)
    _locate(ax.yaxis, ylog)
    cb.set_label(_label(ds[var]))
    ax.set_xlabel(_label(ds[x]))
    ax.set_ylabel(_label(ds[y]))
    ax.set_title(title if title is not None else
                 f"{ds.attrs.get('controller', '')}, {ds.attrs.get('road', '')} at "
                 f"{3.6 * float(ds.attrs.get('speed', 0)):g} km/h, {ds.attrs.get('load', '')} "
                 "load")
    _declutter(fig, ax.xaxis, rotate=True)
    _declutter(fig, ax.yaxis, rotate=False)
    if handles:
        _legend_below(fig, ax, handles)
    if path is not None:
        from .plots import save_figure

        save_figure(fig, path)
    return fig


