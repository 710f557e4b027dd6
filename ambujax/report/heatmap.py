"""Heat maps of a sweep: a metric over two axes, with the constraint boundaries drawn."""

from __future__ import annotations

import numpy as np

from ..design import CONSTRAINTS
from ..simulation import STATUS_OK

_LABEL = {c.margin: c.label for c in CONSTRAINTS}


_MARGIN_STYLE = {"margin_force": ("tab:red", "-"), "margin_stroke": ("cyan", "--"),
                 "margin_speed": ("tab:orange", "-."), "margin_rms_force": ("magenta", ":")}


def _label(da) -> str:
    unit = da.attrs.get("units", "")
    long = da.attrs.get("long_name", da.name)
    return f"{long} ({unit})" if unit and unit != "1" else str(long)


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

    Each margin in `margins` (default: force, stroke and speed, and on random roads the r.m.s.
    force too) is drawn as the contour where it crosses zero; the side where it is negative
    violates that limit; with `shade_infeasible` the cells (grid) that violate any of them are
    also hatched in light grey. Failed points (``status`` not ok) are hatched and marked with
    ``x``.
    A grid sweep gives a cell map; a Latin hypercube (dimension ``sample``) gives a scatter, its
    boundaries from a triangulation. Other grid dimensions must be fixed with `select` (a dict
    for ``Dataset.sel``, nearest value). Axes spanning 10x or more of positive values are drawn
    on a log scale unless `xlog` / `ylog` say otherwise.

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
        if len(xv) >= 2 and len(yv) >= 2:
            for m in margins:
                mv = np.asarray(ds[m].transpose(y, x).values, float)
                mv = np.ma.masked_where(failed | ~np.isfinite(mv), mv)
                if mv.count() and mv.min() < 0 < mv.max():
                    color, ls = _MARGIN_STYLE.get(m, ("k", "-"))
                    ax.contour(xv, yv, mv, levels=[0.0], colors=[color], linestyles=[ls],
                               linewidths=2)
                    handles.append(Line2D([], [], color=color, ls=ls, lw=2,
                                          label=f"{_LABEL[m]} limit ({m} = 0)"))
        xe, ye = _edges(xv, xlog), _edges(yv, ylog)
        from matplotlib.patches import Rectangle

        if shade_infeasible and margins:
            worst = np.min([np.asarray(ds[m].transpose(y, x).values, float) for m in margins],
                           axis=0)
            veil = (worst < 0) & ~failed
            for j, i in zip(*np.nonzero(veil)):
                ax.add_patch(Rectangle((xe[i], ye[j]), xe[i + 1] - xe[i], ye[j + 1] - ye[j],
                                       fill=False, hatch="//", edgecolor="0.85", lw=0))
            if veil.any():
                handles.append(Patch(facecolor="0.5", hatch="//", edgecolor="0.85",
                                     label="violates a limit"))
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
    cb.set_label(_label(ds[var]))
    ax.set_xlabel(_label(ds[x]))
    ax.set_ylabel(_label(ds[y]))
    if handles:
        leg = ax.legend(handles=handles, fontsize=8, loc="best", framealpha=0.85)
        leg.get_frame().set_facecolor("0.85")
    ax.set_title(title if title is not None else
                 f"{ds.attrs.get('controller', '')}, {ds.attrs.get('road', '')} at "
                 f"{3.6 * float(ds.attrs.get('speed', 0)):g} km/h, {ds.attrs.get('load', '')} "
                 "load")
    if path is not None:
        from .plots import save_figure

        save_figure(fig, path)
    return fig


