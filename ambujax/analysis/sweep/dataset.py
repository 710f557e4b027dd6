"""A sweep's results as data: output names, CF units and long names, NetCDF and CSV files."""

from __future__ import annotations

import csv
import io as _io
from pathlib import Path

import jax
import numpy as np

from ... import params as P
from ... import controllers as _controllers
from ...design import CONSTRAINTS
from ...simulation import METRICS


from .plan import _split_index

# ------------------------------------------------------------------------------------------------
# Names, units and long names
# ------------------------------------------------------------------------------------------------

_SPECIAL_INFO = {
    "speed": ("m/s", "vehicle speed"),
    "added_mass": ("kg", "mass added at the compartment CG"),
}
MARGINS = {c.margin: ("1", f"{c.label} margin, 1 - {c.metric} / {c.limit.split('.')[-1]}",
                      c.label) for c in CONSTRAINTS}
"""Constraint margins (`ambujax.design.CONSTRAINTS`): name -> (units, long name, short label)."""


def sweep_outputs() -> tuple[str, ...]:
    """Names of the per-point numeric outputs, in order: the metrics of `ride_metrics`
    (`ambujax.simulation.METRICS`), the margins (`MARGINS`) and ``status``."""
    return tuple(METRICS) + tuple(MARGINS) + ("status",)


_outputs = sweep_outputs


def _udunits(unit: str) -> str:
    """A unit as UDUNITS / CF attributes spell it: ASCII powers, ``1`` for dimensionless."""
    unit = unit.replace("²", "^2").replace("³", "^3").replace("⁴", "^4")
    return "1" if unit in ("-", "") else unit


def _info(name) -> tuple[str, str]:
    """(units, long_name) of an output, an axis or a coordinate (units as CF spells them)."""
    base, idx = _split_index(name)
    info = None
    if base in METRICS:
        info = METRICS[base]
    elif base in _SPECIAL_INFO:
        info = _SPECIAL_INFO[base]
    elif base in P.leaf_names():
        meta = P.field_info(base)
        info = meta["unit"], meta["label"]
    elif base.partition(".")[0] in _controllers.names():
        prefix, _, field = base.partition(".")
        try:
            t = _controllers.get(prefix).tunable(field)
            info = t.unit, t.label
        except ValueError:
            pass
    if info is not None:
        unit, long = info
        if idx is not None:
            long = f"{long}, entry {list(idx)}"
        return _udunits(unit), long
    if base in MARGINS:
        return MARGINS[base][:2]
    if base == "status":
        return "1", "outcome of the simulation"
    if base == "reason":
        return "1", "meaning of status"
    return "unknown", name


# ------------------------------------------------------------------------------------------------
# Files
# ------------------------------------------------------------------------------------------------


def _columns(ds) -> dict:
    """One flat column per axis and per output, one entry per point (C order of the grid)."""
    dims = list(ds["status"].dims)
    cols = {}
    if dims == ["sample"]:
        cols["sample"] = np.asarray(ds["sample"].values)
        for name in ds.coords:
            if name != "sample":
                cols[name] = np.asarray(ds[name].values)
    else:
        mesh = np.meshgrid(*[np.asarray(ds[d].values) for d in dims], indexing="ij")
        for d, m in zip(dims, mesh):
            cols[d] = m.reshape(-1)
    for name in ds.data_vars:
        cols[name] = np.asarray(ds[name].transpose(*dims).values).reshape(-1)
    return cols


def _csv_text(ds) -> str:
    cols = _columns(ds)
    buf = _io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(list(cols))
    kinds = {k: np.asarray(v).dtype.kind for k, v in cols.items()}
    for i in range(len(cols["status"])):
        w.writerow([str(v[i]) if kinds[k] in "US" else str(int(v[i])) if kinds[k] in "iub"
                    else repr(float(v[i])) for k, v in cols.items()])
    return buf.getvalue()


def save(ds, out, stem: str = "sweep") -> dict:
    """Write `ds` to ``OUT/STEM.nc`` (NetCDF 3, ``engine="scipy"``) and ``OUT/STEM.csv`` (one row
    per point: the axes' values, then every output), both atomically. Only process 0 writes.

    **Returns:** dict ``{"netcdf": path, "csv": path}``.
    """
    from ...io import atomic_write_bytes, atomic_write_text

    out = Path(out)
    paths = {"netcdf": out / f"{stem}.nc", "csv": out / f"{stem}.csv"}
    if not _is_writer():
        return paths
    data = ds.to_netcdf(path=None, engine="scipy", format="NETCDF3_64BIT")
    atomic_write_bytes(paths["netcdf"], bytes(data))
    atomic_write_text(paths["csv"], _csv_text(ds))
    return paths



def _is_writer() -> bool:
    """Whether this process writes files (process 0 of a multi-host run)."""
    return jax.process_index() == 0
