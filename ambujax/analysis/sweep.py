"""Sweeps of a ride over a grid or a Latin-hypercube sample of any parameters.

A sweep evaluates one **case** — a road, a speed, a load, a controller, a duration and a sample
interval (`Case`) — at many **points**, each point giving values to the sweep's **axes**
(`Axis`). Every point is one closed-loop simulation (`ambujax.simulate`); what comes back per
point are the scalar comfort and hardware metrics of `ambujax.ride_metrics`, the commanded peak
force, the normalized constraint margins and a status. The result is an `xarray.Dataset`.

**Axes.** An axis name is one of

* ``"speed"``: the vehicle speed (m/s);
* ``"added_mass"``: a point mass (kg, ≥ 0) added to the compartment *at its centre of gravity*
  (that of the compartment with the case's load), through `ambujax.params.with_payload`; the
  controller is not told (as the optimizer's Table 5 load);
* a path into `ambujax.Params`, e.g. ``"air_spring.volume"`` (V0, m³), ``"air_spring.damping"``
  (C_a, N s/m), ``"suspension.k_front"`` (N/m), ``"motor.peak_force"`` (N); units are those of
  the field (SI, `ambujax.params.field_info`). This covers the hardware variables of the default
  design space. A swept parameter changes the vehicle *and* the parameters a model-based
  controller is designed on (a point is a different vehicle, designed for as the optimizer
  does); the load (`Case.load`, ``added_mass``) is never known to the controller;
* a tunable of the case's controller, ``"NAME.FIELD"`` (declared with the controller, see
  `ambujax.controllers.registry`): ``"mrac.lam"`` (rad/s), ``"mrac.gamma_x"``,
  ``"skyhook.gain"`` (N s/m), ``"lqr.force_scale"`` (N), ``"pole.omega"`` (rad/s), ...; the
  other tunables keep the values of the case's design, or else their declared defaults.

Every axis value is a scalar. For an array-valued variable (``mrac.lam`` has shape (3,),
``mrac.k_ff`` (3, 6 + 2N) with N preview lags) the scalar is **broadcast to every entry**; append an index to sweep one
entry only, the others keeping their case values: ``"mrac.lam[1]"`` (pitch),
``"mrac.k_ff[0,3]"``, ``"pole.omega[2]"``. Unknown names raise `ValueError` listing the valid
kinds before anything is computed; so do non-physical values (a negative volume, a zero speed):
every parameter value is checked with `ambujax.params.validate` on the case's vehicle (grid: each
value of each axis; Latin hypercube: the two bounds of each axis). Values outside the
optimizer's bounds are allowed.

**Methods.** ``"grid"``: the Cartesian product of the axes' values; the result's dimensions are
named after the axes (in order) and carry their values as coordinates. ``"lhs"``: `samples`
points of a seeded Latin hypercube over the axes' ``[lower, upper]`` ranges (linear or log
scale): each axis's range is cut into `samples` equal strata (equal in log for a log axis) and
every stratum is hit exactly once per axis; the dimension is ``sample`` and each axis is a
coordinate along it.

**Outputs** per point (data variables, every one with ``units`` and ``long_name``): the scalar
metrics of `ambujax.ride_metrics` (``a_w``, ``a_w_head``, ``vdv``, ``mtvv``, ``crest_factor``,
``peak_acc``, ``max_stroke``, ``max_force``, ``max_speed``, ``rms_force``), ``max_force_cmd``
(largest |commanded| motor force, N), the margins ``margin_force`` = 1 − max_force_cmd /
peak_force, ``margin_stroke`` = 1 − max_stroke / stroke_limit, ``margin_speed`` = 1 − max_speed /
max_speed and ``margin_rms_force`` = 1 − rms_force / continuous_force (limits from the point's
``params.motor``; the same constraints as `ambujax.analysis.optimize.Problem.evaluate`, unsmoothed; a
margin ≥ 0 means the limit holds; the optimizer applies the r.m.s. one on random roads only, it is
reported for every road), ``status`` (int: one of `ambujax.simulation.STATUS_CODES`; a run whose
trajectory is fine but whose metrics are not finite is ``STATUS_NONFINITE``) and ``reason`` (its
`ambujax.simulation.status_message`). Every metric and margin of a failed point is NaN (in the
NetCDF and the CSV alike), never a number that reads as a result, and its ``reason`` says why;
the other points are not affected.

**Chunks.** The points are evaluated by one jitted, vmapped function in chunks of equal size (the
last chunk is padded by repeating its last point, and the padding is dropped), so the function is
compiled once for the whole sweep. Only the per-point scalars leave the compiled function; the
trajectories stay inside it. The chunk size is `chunk_size`, or else what fits a memory budget
(`memory_budget` bytes, default `default_memory_budget`: a quarter of the physical memory, or of
the accelerators' memory) at an estimated 4x the bytes of one point's trajectory (from
`jax.eval_shape`); it is rounded up to a multiple of the number of devices.

**Sharding.** Each chunk's point axis is sharded over `devices` (default ``jax.devices()``) with a
`jax.sharding.NamedSharding` over a 1-D `jax.sharding.Mesh` (axis ``"points"``); the case's
vehicle, road and controller are replicated. The compiled function is a `jax.shard_map` of the
per-point function, vmapped over each device's points, so each device evaluates only its own
points, with no communication between devices. (On the CPU with several devices the points of a
device are evaluated one at a time, `jax.lax.map`, to avoid a deadlock of jaxlib 0.10's batched
CPU LAPACK kernels; see `sweep`'s `micro_batch`.) Try it on one machine with virtual CPU devices:
``XLA_FLAGS=--xla_force_host_platform_device_count=4`` (set before JAX is imported).

**Several hosts** (not exercised by the tests): call ``jax.distributed.initialize()`` first on
every host, then run the *same* script with the same sweep on every host. ``jax.devices()`` then
lists the devices of all hosts and the mesh spans them all; every host builds the same point table
(it is deterministic, seeds included) and feeds only its local shard of each chunk
(`jax.make_array_from_callback` asks each process for the shards of its own devices); the
per-point results are gathered to every host (``multihost_utils.process_allgather``). Only
process 0 writes checkpoints and files (`save` does nothing on the other processes), so
`checkpoint_dir` must be on a file system all hosts see, for a resumed run to find the chunks.

**Checkpoints and resume.** With `checkpoint_dir`, every completed chunk is written atomically
as an NPZ archive (`ambujax.io.recorder.save_checkpoint`: no pickle), next to ``sweep.json``, the
run manifest, which holds the fingerprint of the sweep's definition
(`ambujax.io.recorder.config_hash` of the case, the design, the base parameters, the method and
every point's values) and the chunk size. The folder rules (`ambujax.io.recorder.open_run_folder`):

- Running the *same* sweep again with the same folder resumes without being asked: it loads the
  completed chunks and computes only the others (an interrupted sweep resumes; the results are
  identical to an uninterrupted run). A sweep's chunks are pure results of its definition, with
  no history to lose, so resuming is always safe; there is no `resume` switch.
- A *different* sweep into a folder that holds a sweep (``sweep.json`` or ``chunk_*`` files) is
  refused with a `ValueError` naming both fingerprints' short forms; `overwrite=True` (CLI:
  ``--overwrite``) first moves the earlier sweep's files into
  ``checkpoint_dir/previous-<UTC time>/`` (the CLI moves everything it wrote into
  ``OUT/previous-<UTC time>/``); nothing is deleted.
- A chunk file that can't be used (truncated, empty, garbage, another sweep's) is renamed
  ``chunk_NNNNNN.npz.damaged-<UTC time>`` with a warning and computed again.

**Progress** is shown on stderr (points done / total, points per second, estimated time left);
``progress=False`` turns it off, a callable ``progress(done, total)`` receives the counts
instead.

**Files.** `save` writes NetCDF 3 (``engine="scipy"``; ``reason`` is stored as characters, and
``status`` carries CF ``flag_values`` / ``flag_meanings``) and CSV (one row per point), both
atomically. `plot_heatmap` draws a metric over two axes with the constraint boundaries.
"""

from __future__ import annotations

import csv
import dataclasses
import io as _io
import json
import math
import os
import re
import sys
import time
from pathlib import Path
from typing import Callable, Mapping

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import _checks as C
from .. import params as P
from .. import road as R
from .. import validation as _validation
from .. import controllers as _controllers
from ..design import (CONSTRAINTS, DEFAULT_CONTROLLER, design_space, read_design, resolve,
                     ride_outputs)
from ..simulation import METRICS, STATUS_CODES, STATUS_OK, STATUS_WORDS, simulate, status_message

__all__ = [
    "Case", "Axis", "sweep", "save", "plot_heatmap", "load_config", "from_config",
    "default_memory_budget", "chunk_traces", "MARGINS", "sweep_outputs",
]

METHODS = ("grid", "lhs")
MESH_AXIS = "points"
"""Name of the mesh axis the points are sharded over."""
_ESTIMATE_FACTOR = 4
"""Bytes of one point's working set per byte of its trajectory (the stacked scan history, its
drive terms and the recomputed outputs live at once): a deliberate overestimate."""
_MEMORY_FRACTION = 0.25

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
# The definition: case and axes
# ------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Case:
    """The ride every point of a sweep shares.

    - `road`: ``"step"``, ``"watt"``, ``"iso8608:CLASS[:SEED]"`` or a ``.csv`` profile
      (`ambujax.road.parse_road`).
    - `speed`: vehicle speed (m/s).
    - `load`: ``"nominal"`` or ``"table5"`` (the controller is designed on the nominal load).
    - `controller`: the registry name of the controller (`ambujax.controllers.names`:
      ``"passive"``, ``"skyhook"``, ``"pole"``, ``"lqr"``, ``"mrac"``, or one registered by
      the user), designed on each point's nominal vehicle with the settings of `design`.
    - `design`: the design the vehicle and the controller come from: ``None`` for the paper's
      vehicle and the controller's declared defaults, a design file written by
      ``ambujax optimize`` (``design.toml`` / ``design.json``, read by
      `ambujax.design.read_design` and checked against its design space), or a dict name ->
      physical value (``"air_spring.volume"``, ``"skyhook.gain"``, ...). Its physical
      parameters apply to every controller; its controller settings (``"NAME.FIELD"``) apply
      when NAME is the case's controller, and are ignored otherwise (a sweep of the skyhook on
      the hardware of an optimized MRAC design).
    - `duration`: simulated time (s); `dt`: controller sample interval (s).
    """

    road: str = "watt"
    speed: float = 20.0 / 3.6
    load: str = "nominal"
    controller: str = DEFAULT_CONTROLLER
    design: object = None
    duration: float = 10.0
    dt: float = 1e-3

    def __post_init__(self):
        _controllers.get(self.controller)  # an unknown name lists the registered ones
        if self.load not in P.LOAD_CASES:
            raise ValueError(f"load {self.load!r} is unknown; choose one of "
                             f"{', '.join(P.LOAD_CASES)}.")
        C.number("Case.speed", self.speed, _validation.SPEED, "m/s")
        for name in ("duration", "dt"):
            C.number(f"Case.{name}", getattr(self, name), C.POSITIVE, "s")
        if self.duration < self.dt:
            raise ValueError(f"Case.duration = {self.duration} s must be at least one sample "
                             f"(dt = {self.dt} s).")
        if not isinstance(self.road, str):
            raise ValueError(f"Case.road must be a road spec string, got {self.road!r}.")


@dataclasses.dataclass(frozen=True)
class Axis:
    """One sweep axis: its `name` (see the module docstring) and its values.

    Give either `values` (an explicit list, grid only) or `lower` and `upper` with `scale`
    (``"linear"`` or ``"log"``) and, for a grid, `num` points (``numpy.linspace`` /
    ``numpy.geomspace``, ends included). A Latin hypercube uses `lower`, `upper` and `scale`.
    Values are in the SI unit of the named quantity.
    """

    name: str
    values: tuple | None = None
    lower: float | None = None
    upper: float | None = None
    num: int | None = None
    scale: str = "linear"

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"an axis needs a name (a string), got {self.name!r}.")
        if self.values is not None:
            if isinstance(self.values, (str, bytes)):
                raise ValueError(f"axis {self.name!r}: values = {self.values!r} must be a list of "
                                 "numbers, not text.")
            v = C.numbers_array(f"axis {self.name!r}: values", self.values)
            if v.ndim != 1 or v.size == 0:
                raise ValueError(f"axis {self.name!r}: values must be a non-empty list of "
                                 f"scalars, got shape {v.shape}.")
            if not np.all(np.isfinite(v)):
                raise ValueError(f"axis {self.name!r}: values {v.tolist()} must be finite.")
            object.__setattr__(self, "values", tuple(float(x) for x in v))
        if self.scale not in ("linear", "log"):
            raise ValueError(f"axis {self.name!r}: scale {self.scale!r} must be 'linear' or "
                             "'log'.")
        for f in ("lower", "upper"):
            x = getattr(self, f)
            if x is not None:
                object.__setattr__(self, f, C.number(f"axis {self.name!r}: {f}", x))
        if (self.lower is None) != (self.upper is None):
            raise ValueError(f"axis {self.name!r}: give both lower and upper.")
        if self.lower is not None:
            if self.values is not None:
                raise ValueError(f"axis {self.name!r}: give either values or lower/upper, not "
                                 "both.")
            if not self.upper > self.lower:
                raise ValueError(f"axis {self.name!r}: upper = {self.upper} must exceed lower "
                                 f"= {self.lower}.")
            if self.scale == "log" and not self.lower > 0:
                raise ValueError(f"axis {self.name!r}: a log scale needs lower > 0 (got "
                                 f"{self.lower}).")
        if self.num is not None:
            object.__setattr__(self, "num", C.integer(f"axis {self.name!r}: num", self.num,
                                                      low=1))
        if self.values is None and self.lower is None:
            raise ValueError(f"axis {self.name!r}: give values = [...] or lower and upper "
                             "(and num for a grid).")

    def grid_values(self) -> np.ndarray:
        """The axis's values on a grid."""
        if self.values is not None:
            return np.asarray(self.values, float)
        if self.num is None:
            raise ValueError(f"axis {self.name!r}: a grid axis given by lower/upper needs num "
                             "(the number of points).")
        if self.scale == "log":
            return np.geomspace(self.lower, self.upper, self.num)
        return np.linspace(self.lower, self.upper, self.num)


_INDEX_RE = re.compile(r"^([A-Za-z_][A-Za-z0-9_.]*?)(?:\[\s*(\d+(?:\s*,\s*\d+)*)\s*\])?$")


def _split_index(name: str):
    m = _INDEX_RE.match(name)
    if m is None:
        return name, None
    idx = None if m.group(2) is None else tuple(int(i) for i in m.group(2).split(","))
    return m.group(1), idx


@dataclasses.dataclass(frozen=True)
class _AxisSpec:
    """A resolved axis (static: it decides what the compiled function replaces)."""

    name: str
    kind: str  # "speed" | "added_mass" | "param" | "controller"
    target: str
    index: tuple | None
    shape: tuple


def _valid_kinds_text(controller: str) -> str:
    spec = _controllers.get(controller)
    tunables = ", ".join(f"'{controller}.{t.name}'" for t in spec.tunables) or "none"
    return ("a sweep axis is one of: 'speed' (m/s); 'added_mass' (kg, at the compartment CG); a "
            f"path into ambujax.Params ({', '.join(P.leaf_names())}); a tunable of the case's "
            f"controller {controller!r} ({tunables}); append [i] or [i,j] to sweep one entry "
            "of an array-valued one (e.g. 'mrac.lam[1]').")


def _resolve_axis(name: str, case: Case, base: P.Params, settings: dict) -> _AxisSpec:
    """What axis `name` sets, and its shape (`settings`: the case controller's settings)."""
    root, index = _split_index(name)
    if _INDEX_RE.match(name) is None:
        raise ValueError(f"unknown sweep axis {name!r}: not a valid name. "
                         + _valid_kinds_text(case.controller))
    if root in ("speed", "added_mass"):
        kind, target, shape = root, "", ()
    else:
        try:
            kind, target = resolve(root, case.controller)
        except ValueError as e:
            raise ValueError(f"sweep axis {name!r}: {e}" if "is a tunable of" in str(e)
                             else f"unknown sweep axis {name!r}: "
                             + _valid_kinds_text(case.controller)) from None
        shape = (np.shape(settings[target]) if kind == "controller"
                 else tuple(jnp.shape(P.get_path(base, target))))
    if index is not None:
        if len(index) != len(shape) or any(not 0 <= i < n for i, n in zip(index, shape)):
            raise ValueError(f"sweep axis {name!r}: index {list(index)} does not fit the "
                             f"variable's shape {shape}; use one index per dimension, each "
                             "below its size (or no index to broadcast the value).")
        shape = ()
    return _AxisSpec(name=name, kind=kind, target=target, index=index, shape=shape)


def _as_axes(axes) -> list[Axis]:
    if isinstance(axes, Axis):
        axes = [axes]
    if isinstance(axes, Mapping):
        out = []
        for name, v in axes.items():
            out.append(v if isinstance(v, Axis) else
                       Axis(name, **v) if isinstance(v, Mapping) else Axis(name, values=tuple(
                           np.atleast_1d(np.asarray(v, float)).tolist())))
        axes = out
    axes = list(axes)
    for a in axes:
        if not isinstance(a, Axis):
            raise ValueError(f"sweep axes must be Axis objects or a dict name -> values; got "
                             f"{a!r}.")
    if not axes:
        raise ValueError("a sweep needs at least one axis.")
    names = [a.name for a in axes]
    if len(set(names)) != len(names):
        raise ValueError(f"sweep axes must have distinct names; got {names}.")
    reserved = {"sample"} | set(METRICS) | set(MARGINS) | {"status", "reason"}
    for n in names:
        if n in reserved:
            raise ValueError(f"sweep axis name {n!r} is reserved for an output.")
    return axes


# ------------------------------------------------------------------------------------------------
# The case's fixed parts: vehicle, road, controller settings
# ------------------------------------------------------------------------------------------------


def _design_values(design, controller: str) -> dict:
    """Physical design values (name -> numpy array) of `design` for a case with `controller`:
    every value checked against its design space (bounds and shapes); the settings of another
    controller are dropped."""
    if design is None:
        return {}
    if isinstance(design, (str, os.PathLike)):
        owner, values = read_design(design)
    elif isinstance(design, Mapping):
        values = {k: C.numbers_array(f"Case.design[{k!r}]", v) for k, v in design.items()}
        prefixes = {k.partition(".")[0] for k in values} & set(_controllers.names())
        if len(prefixes) > 1:
            raise ValueError(f"Case.design sets several controllers ({', '.join(sorted(prefixes))});"
                             " give the settings of one.")
        owner = prefixes.pop() if prefixes else controller
        for k in values:  # checked by the rules when the vehicle and the controller are built
            resolve(k, owner)  # an unknown name lists the valid ones
    else:
        raise ValueError(f"Case.design must be None, a design file or a dict of values; got "
                         f"{type(design).__name__}.")
    if not isinstance(design, Mapping):  # a design file: inside its design space's bounds
        space = design_space(controller=owner)
        known = {v.name for v in space.variables}
        space.from_values({k: v for k, v in values.items() if k in known})
    if owner != controller:
        values = {k: v for k, v in values.items() if resolve(k, owner)[0] == "param"}
    return values


def _settings(design: dict, controller: str) -> dict:
    """The settings of the case's controller (tunable name -> numpy array): its declared
    defaults, then the design's values; checked by building the controller once."""
    spec = _controllers.get(controller)
    settings = spec.defaults()
    settings.update({resolve(k, controller)[1]: np.asarray(v, float) for k, v in design.items()
                     if resolve(k, controller)[0] == "controller"})
    try:
        spec.make(P.Params(), settings)  # shapes and ranges, on concrete values
    except (ValueError, TypeError) as e:
        raise ValueError(f"the case's {controller} settings do not make a controller: {e}") \
            from None
    return settings


def _set(leaf, index, value):
    """`leaf` with `value` at `index` (or broadcast to all of it), in the leaf's dtype."""
    leaf = jnp.asarray(leaf)
    value = jnp.asarray(value, leaf.dtype)
    if index is None:
        return jnp.broadcast_to(value, leaf.shape)
    return leaf.at[index].set(value)


class _Base(eqx.Module):
    """The arrays every point shares (replicated over the devices)."""

    params: P.Params
    road: R.Road
    speed: jax.Array
    settings: dict


@dataclasses.dataclass(frozen=True)
class _Static:
    """What the compiled function is specialized on (hashable)."""

    axes: tuple
    controller: str
    load: str
    duration: float
    dt: float


def _base(case: Case, params: P.Params | None, design: dict) -> _Base:
    params = P.Params() if params is None else params
    if not isinstance(params, P.Params):
        raise TypeError(f"params must be ambujax.Params, got {type(params).__name__}.")
    settings = _settings(design, case.controller)
    for name, v in design.items():
        if resolve(name, case.controller)[0] == "param":
            params = P.set_path(params, name, jnp.asarray(v, float))
    P.validate(P.load_case(case.load, params))
    road = R.parse_road(case.road)
    f = jnp.result_type(float)

    def cast(x):
        return jnp.asarray(x, f) if eqx.is_inexact_array(x) or isinstance(x, float) else x

    params, road = jax.tree_util.tree_map(cast, (params, road))
    return _Base(params=params, road=road, speed=jnp.asarray(case.speed, f),
                 settings={k: jnp.asarray(v, f) for k, v in settings.items()})


def _check_values(spec: _AxisSpec, values: np.ndarray, case: Case, base: _Base):
    """Raise `ValueError` for a non-physical value of an axis (concrete, before any compute)."""
    values = np.unique(np.asarray(values, float))
    if not np.all(np.isfinite(values)):
        raise ValueError(f"sweep axis {spec.name!r}: values {values.tolist()} must be finite.")

    def bad(rule):
        raise ValueError(f"sweep axis {spec.name!r}: values {values.tolist()} are not physical; "
                         f"they must be {rule}.")

    if spec.kind == "speed":
        _validation.check_speed(values)
    elif spec.kind == "added_mass":
        if np.any(values < 0):
            bad(">= 0 kg (a mass added to the compartment)")
    elif spec.kind == "controller":  # the range the controller accepts, declared with it
        t = _controllers.get(case.controller).tunable(spec.target)
        if np.any(t.rule.bad(values)):
            bad(t.rule.text(t.unit))
    else:
        for v in values:
            leaf = P.get_path(base.params, spec.target)
            p = P.set_path(base.params, spec.target, _set(leaf, spec.index, v))
            try:
                P.validate(P.load_case(case.load, p))
            except ValueError as e:
                raise ValueError(f"sweep axis {spec.name!r}: the value {v!r} is not physical: "
                                 f"{e}") from None


# ------------------------------------------------------------------------------------------------
# The per-point function
# ------------------------------------------------------------------------------------------------


def _add_mass_at_cg(params: P.Params, mass) -> P.Params:
    """Append a payload slot of `mass` (kg) at the current compartment CG."""
    c = params.compartment
    comp = P.compartment_rigid_body(params)
    xc, yc = P.avi_centre(params)
    return P.with_payload(params, jnp.concatenate([c.payload_mass, jnp.reshape(mass, (1,))]),
                          jnp.concatenate([c.payload_dx, jnp.reshape(comp.x - xc, (1,))]),
                          jnp.concatenate([c.payload_dy, jnp.reshape(comp.y - yc, (1,))]))


def _point_ride(static: _Static, base: _Base, x: dict):
    """(ride params, road, controller, speed) of one point with axis values `x` (name -> 0-d)."""
    p = base.params
    settings = dict(base.settings)
    speed, added = base.speed, None
    for ax in static.axes:
        v = x[ax.name]
        if ax.kind == "param":
            p = P.set_path(p, ax.target, _set(P.get_path(p, ax.target), ax.index, v))
        elif ax.kind == "controller":
            settings[ax.target] = _set(settings[ax.target], ax.index, v)
        elif ax.kind == "speed":
            speed = v
        else:
            added = v
    # Designed on the point's nominal vehicle, as `DesignSpace.controller` does.
    ctrl = _controllers.get(static.controller).make(p, settings)
    ride = P.load_case(static.load, p)
    if added is not None:
        ride = _add_mass_at_cg(ride, added)
    return ride, base.road, ctrl, speed


def _point_trajectory(static: _Static, base: _Base, x: dict):
    ride, road, ctrl, speed = _point_ride(static, base, x)
    return simulate(ride, road, ctrl, speed=speed, duration=static.duration, dt=static.dt)


def _point(static: _Static, base: _Base, x: dict) -> dict:
    """Every per-point output (0-d arrays) of one point."""
    ride, road, ctrl, speed = _point_ride(static, base, x)
    traj = simulate(ride, road, ctrl, speed=speed, duration=static.duration, dt=static.dt)
    out = ride_outputs(traj, ride)  # a failed point: every metric NaN, its status says why
    return {k: out[k] for k in _outputs()}


def chunk_traces() -> int:
    """How many times the chunk function has been traced (compiled) in this process: once per
    sweep structure (axis names, controller, load, duration, dt, chunk size), however many
    chunks (counted by `equinox.debug.assert_max_traces`)."""
    return eqx.debug.get_num_traces(_chunk)


"""How many times the chunk function has been traced (compiled) in this process: once per sweep
structure (axis names, controller, load, duration, dt, chunk size), however many chunks."""


@eqx.filter_jit
@eqx.debug.assert_max_traces(max_traces=None)
def _chunk(static: _Static, mesh, micro_batch, base: _Base, x: dict) -> dict:
    """The outputs of a chunk of points `x` (name -> (c,)), sharded over `mesh`.

    `jax.shard_map` runs the per-point function on each device's own points: XLA's partitioner
    would otherwise gather the batch around the batched linear solves (every device computing
    every point, with collectives between them). Each device vmaps over all its points, or over
    `micro_batch` points at a time (`jax.lax.map`)."""
    spec = jax.sharding.PartitionSpec(MESH_AXIS)

    def local(b, xs):
        def one(xi):
            return _point(static, b, xi)

        if micro_batch is None:
            return jax.vmap(one)(xs)
        return jax.lax.map(one, xs, batch_size=None if micro_batch == 1 else micro_batch)

    # check_vma=False: the simulator's scans start from device-invariant carries (zeros) that
    # become device-varying; the check would ask for casts the computation does not need.
    return jax.shard_map(local, mesh=mesh, in_specs=(jax.sharding.PartitionSpec(), spec),
                         out_specs=spec, check_vma=False)(base, x)


# ------------------------------------------------------------------------------------------------
# Points, chunks, devices
# ------------------------------------------------------------------------------------------------


def _lhs_unit(n: int, d: int, seed: int) -> np.ndarray:
    """(n, d) Latin-hypercube sample of [0, 1)^d: one point per stratum [i/n, (i+1)/n) per axis."""
    rng = np.random.default_rng(seed)
    u = np.empty((n, d))
    for j in range(d):
        u[:, j] = (rng.permutation(n) + rng.uniform(size=n)) / n
    return u


def _points(axes: list[Axis], method: str, samples, seed) -> tuple[dict, dict]:
    """(point values name -> (n,), layout) of the sweep."""
    if method not in METHODS:
        raise ValueError(f"method {method!r} is unknown; choose 'grid' or 'lhs'.")
    if method == "grid":
        if samples is not None:
            raise ValueError("samples is for method='lhs'; a grid has the product of its axes' "
                             "sizes.")
        vals = [a.grid_values() for a in axes]
        mesh = np.meshgrid(*vals, indexing="ij")
        pts = {a.name: m.reshape(-1) for a, m in zip(axes, mesh)}
        return pts, {"dims": tuple(a.name for a in axes), "shape": tuple(v.size for v in vals),
                     "coords": {a.name: v for a, v in zip(axes, vals)}}
    if samples is None or int(samples) != samples or samples < 1:
        raise ValueError(f"method='lhs' needs samples = a positive integer (got {samples!r}).")
    samples = int(samples)
    for a in axes:
        if a.lower is None:
            raise ValueError(f"axis {a.name!r}: a Latin hypercube needs lower and upper (and "
                             "scale), not a list of values.")
    u = _lhs_unit(samples, len(axes), int(seed))
    pts = {}
    for j, a in enumerate(axes):
        if a.scale == "log":
            lo, hi = math.log(a.lower), math.log(a.upper)
            v = np.exp(lo + (hi - lo) * u[:, j])
        else:
            v = a.lower + (a.upper - a.lower) * u[:, j]
        pts[a.name] = np.clip(v, a.lower, a.upper)
    return pts, {"dims": ("sample",), "shape": (samples,), "coords": {}}


def default_memory_budget(devices=None) -> int:
    """Bytes a sweep may use for one chunk: a quarter of the accelerators' memory (summed over
    `devices`, from ``device.memory_stats()``) or, on CPU, of the physical memory
    (``os.sysconf``); 2 GiB where neither is known."""
    devices = list(jax.devices() if devices is None else devices)
    limits = []
    for d in devices:
        try:
            stats = d.memory_stats()
        except Exception:  # noqa: BLE001 - backends without memory statistics
            stats = None
        if stats and stats.get("bytes_limit"):
            limits.append(int(stats["bytes_limit"]))
    if limits and len(limits) == len(devices) and devices[0].platform != "cpu":
        return int(_MEMORY_FRACTION * sum(limits))
    try:
        phys = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        phys = 8 * 2 ** 30
    return int(_MEMORY_FRACTION * phys)


def _bytes_per_point(static: _Static, base: _Base, x0: dict) -> int:
    shapes = jax.eval_shape(lambda b, x: _point_trajectory(static, b, x), base, x0)
    leaves = jax.tree_util.tree_leaves(shapes)
    nbytes = sum(int(np.prod(s.shape)) * np.dtype(s.dtype).itemsize for s in leaves)
    return max(1, _ESTIMATE_FACTOR * nbytes)


def _choose_chunk(static, base, pts, n, chunk_size, memory_budget, devices) -> int:
    """Points per compiled call: `chunk_size`, or what fits the memory budget; at most the
    number of points, rounded up to a multiple of the device count."""
    n_dev = len(devices)
    if chunk_size is not None:
        if isinstance(chunk_size, bool) or int(chunk_size) != chunk_size or chunk_size < 1:
            raise ValueError(f"chunk_size = {chunk_size!r} must be a positive integer.")
        c = min(int(chunk_size), n)
    else:
        budget = default_memory_budget(devices) if memory_budget is None else int(memory_budget)
        x0 = {k: jnp.asarray(v[0]) for k, v in pts.items()}
        c = int(min(n, max(1, budget // _bytes_per_point(static, base, x0))))
    return -(-c // n_dev) * n_dev


def _micro_batch(micro_batch, devices, chunk) -> int | None:
    """Points per vmapped call on each device (None: all of the device's points at once).

    Default: all, except on the CPU with several devices, where it is 1: jaxlib 0.10's CPU
    LAPACK kernels split a batched factorization over XLA's intra-op thread pool and block a
    pool thread waiting for the pieces, so that several device programs, each inside a batched
    solve, can take every thread of the pool and wait for each other for ever (seen with 4
    virtual devices on 2 cores). One point per call keeps every factorization unbatched."""
    if micro_batch is not None:
        per_device = chunk // len(devices)
        return None if int(micro_batch) >= per_device else int(micro_batch)
    if len(devices) > 1 and devices[0].platform == "cpu":
        return 1
    return None


def _put(host: np.ndarray, sharding):
    """A global array from a host array every process holds in full (each feeds its shards)."""
    host = np.array(host, copy=True)  # (np.ascontiguousarray would make a 0-d array 1-d)
    return jax.make_array_from_callback(host.shape, sharding, lambda idx: host[idx])


def _to_host(arr) -> np.ndarray:
    if getattr(arr, "is_fully_addressable", True):
        return np.asarray(arr)
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(arr, tiled=True))


def _is_writer() -> bool:
    return jax.process_index() == 0


class _Progress:
    """Points done / total, rate and time left: one updating line on a terminal, a line per
    chunk otherwise."""

    def __init__(self, stream):
        self.stream = stream
        self.tty = hasattr(stream, "isatty") and stream.isatty()

    def show(self, done, total, rate):
        left = (total - done) / rate if rate > 0 else float("nan")
        width = 24
        bar = "#" * int(width * done / max(total, 1))
        eta = f"{left:.0f} s" if math.isfinite(left) else "?"
        line = f"sweep [{bar:<{width}}] {done}/{total} points  "
        line += (f"{rate:.2f} points/s  ETA {eta}" if rate > 0 else "(loaded from checkpoints)")
        if self.tty:
            print("\r" + line, end="\n" if done >= total else "", file=self.stream, flush=True)
        else:
            print(line, file=self.stream, flush=True)


# ------------------------------------------------------------------------------------------------
# Checkpoints
# ------------------------------------------------------------------------------------------------

_MANIFEST = "sweep.json"


def _chunk_path(folder: Path, i: int) -> Path:
    return folder / f"chunk_{i:06d}.npz"


def _template(c: int) -> dict:
    f = jnp.result_type(float)
    return {k: jax.ShapeDtypeStruct((c,), jnp.int32 if k == "status" else f)
            for k in _outputs()}


def _layout():
    from ..io import recorder

    return recorder.RunLayout(
        kind="sweep", manifest=_MANIFEST, entries=(_MANIFEST, "chunk_*"),
        resume_hint="rerun the same sweep (same definition) into it, which resumes")


def _out_layout():
    """The files `ambujax sweep --out DIR` writes into DIR (its chunks go to DIR/checkpoints)."""
    from ..io import recorder

    return recorder.RunLayout(
        kind="sweep", manifest=f"checkpoints/{_MANIFEST}",
        entries=("sweep.nc", "sweep.csv", "heatmap_*.png", "checkpoints"),
        resume_hint="rerun the same sweep config with the same --out, which resumes")


def _open_checkpoints(folder, chash, chunk_size, user_chunk, n_dev, n_points, overwrite=False):
    """The chunk size to use, after applying the run-folder rules to `folder` (resume the same
    sweep, refuse another one unless `overwrite`) and writing a new sweep's manifest."""
    from ..io import recorder

    folder = Path(folder)
    mode, rec = recorder.open_run_folder(
        folder, _layout(), chash, overwrite=overwrite, resume_same=True,
        manifest_extra={"sweep_hash": chash, "chunk_size": chunk_size, "n_points": n_points},
        writer=_is_writer())
    if mode == "fresh":
        return chunk_size
    saved = rec.get("chunk_size")
    if isinstance(saved, bool) or not isinstance(saved, int) or saved < 1:
        raise ValueError(f"{folder / _MANIFEST} has chunk_size {saved!r}, not a positive integer; "
                         "rerun with overwrite=True (CLI: --overwrite), which moves this sweep "
                         "aside.")
    if user_chunk is not None and saved != chunk_size:
        raise ValueError(f"checkpoint_dir {folder} was written with chunk_size {saved}, "
                         f"this run asks for {chunk_size}; omit chunk_size (the saved one "
                         "is used), use another folder, or start over with overwrite=True "
                         "(CLI: --overwrite).")
    if saved % n_dev:
        raise ValueError(f"checkpoint_dir {folder} was written with chunk_size {saved}, "
                         f"which does not split over {n_dev} devices; resume on a device "
                         "count that divides it, or use another folder.")
    return saved


# ------------------------------------------------------------------------------------------------
# The sweep
# ------------------------------------------------------------------------------------------------


def _definition(case: Case, design: dict, base: _Base, method: str, pts: dict,
                layout: dict) -> dict:
    params = {jax.tree_util.keystr(k).lstrip("."): np.asarray(v).tolist()
              for k, v in jax.tree_util.tree_flatten_with_path(base.params)[0]}
    c = dataclasses.asdict(case)
    c["design"] = None if case.design is None else str(case.design) if isinstance(
        case.design, (str, os.PathLike)) else "dict"
    return {"format": "ambujax-sweep", "version": 1, "case": c,
            "design": {k: np.asarray(v).tolist() for k, v in sorted(design.items())},
            "params": params, "method": method, "dims": list(layout["dims"]),
            "shape": list(layout["shape"]),
            "points": {k: np.asarray(v).tolist() for k, v in pts.items()}}


def sweep(case: Case, axes, *, method: str = "grid", samples: int | None = None, seed: int = 0,
          params: P.Params | None = None, chunk_size: int | None = None,
          memory_budget: int | None = None, checkpoint_dir=None, overwrite: bool = False,
          progress: bool | Callable = True, devices=None, micro_batch: int | None = None):
    """Evaluate `case` at every point of a grid or a Latin hypercube over `axes`.

    **Arguments:**

    - `case`: the shared ride (`Case`).
    - `axes`: a list of `Axis`, or a dict name -> list of values (a grid) or name -> `Axis`.
    - `method`: ``"grid"`` (Cartesian product) or ``"lhs"`` (Latin hypercube of `samples`
      points, seeded by `seed`).
    - `params`: the nominal vehicle (default the paper's `ambujax.Params()`), before the design,
      the load and the axes are applied.
    - `chunk_size`: points per compiled call (rounded up to a multiple of the device count);
      default: what fits `memory_budget` bytes (default `default_memory_budget`).
    - `checkpoint_dir`: folder for completed chunks (see "Checkpoints and resume" in the
      module docstring): a rerun of the same sweep resumes; a folder holding another sweep is
      refused with a `ValueError`, unless `overwrite`.
    - `overwrite`: start afresh even though `checkpoint_dir` holds a sweep (the same or
      another), after moving its files (``sweep.json``, ``chunk_*``) into
      ``checkpoint_dir/previous-<UTC time>/`` (renamed, never deleted).
    - `progress`: show progress on stderr (True), not at all (False), or a callable
      ``progress(done, total)`` called after every chunk.
    - `devices`: the devices to shard each chunk over (default ``jax.devices()``).
    - `micro_batch`: points per vmapped call on each device; default all of them, except on the
      CPU with several devices, where it is 1 (jaxlib 0.10's batched CPU LAPACK kernels can
      deadlock when several device programs run them at once). Results are the same either
      way, to rounding.

    **Returns:** an `xarray.Dataset` (see the module docstring for its variables). Its attrs
    hold the definition (JSON), its hash, the chunk size, the number of chunks loaded from
    checkpoints and computed, the number of failed points and the wall time.
    """
    import xarray as xr

    t_start = time.perf_counter()
    if not isinstance(case, Case):
        raise TypeError(f"case must be an ambujax.analysis.sweep.Case, got {type(case).__name__}.")
    # The settings first, all before any compute.
    if not (progress is True or progress is False or progress is None or callable(progress)):
        raise ValueError(f"progress must be True, False or a callable, got {progress!r}.")
    if micro_batch is not None:
        C.integer("micro_batch", micro_batch, low=1,
                  fix="None evaluates every point of a device at once")
    seed = C.integer("seed", seed, low=0)
    for name, v in (("samples", samples), ("chunk_size", chunk_size),
                    ("memory_budget", memory_budget)):
        if v is not None:
            C.integer(name, v, low=1)
    if checkpoint_dir is not None and Path(checkpoint_dir).exists() \
            and not Path(checkpoint_dir).is_dir():
        raise ValueError(f"checkpoint_dir {checkpoint_dir} is a file, not a folder; give a folder "
                         "for the chunk checkpoints.")
    axes = _as_axes(axes)
    base_params = P.Params() if params is None else params
    design = _design_values(case.design, case.controller)
    settings = _settings(design, case.controller)
    specs = tuple(_resolve_axis(a.name, case, base_params, settings) for a in axes)
    if method not in METHODS:
        raise ValueError(f"method {method!r} is unknown; choose 'grid' or 'lhs'.")
    base = _base(case, params, design)
    # The case's own ride through the validation layer (the dt rule on its vehicle, the speed);
    # each point's vehicle is checked by the rules again inside the compiled sweep (a point that
    # breaks one fails with its reason).
    _validation.check_speed(case.speed)
    _validation.check_dt(P.load_case(case.load, base.params), "isolated", case.dt)
    pts, layout = _points(axes, method, samples, seed)
    for a, spec in zip(axes, specs):
        check = (pts[a.name] if method == "grid" else np.array([a.lower, a.upper]))
        _check_values(spec, check, case, base)
    static = _Static(axes=specs, controller=case.controller, load=case.load,
                     duration=float(case.duration), dt=float(case.dt))
    n = int(np.prod(layout["shape"]))

    devices = list(jax.devices() if devices is None else devices)
    n_dev = len(devices)
    c = _choose_chunk(static, base, pts, n, chunk_size, memory_budget, devices)

    from ..io import recorder

    definition = _definition(case, design, base, method, pts, layout)
    chash = recorder.config_hash(definition)
    folder = None if checkpoint_dir is None else Path(checkpoint_dir)
    if folder is not None:
        c = _open_checkpoints(folder, chash, c, chunk_size, n_dev, n, overwrite)
    n_chunks = -(-n // c)

    micro = _micro_batch(micro_batch, devices, c)
    mesh = jax.sharding.Mesh(np.asarray(devices), (MESH_AXIS,))
    sharded = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(MESH_AXIS))
    replicated = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    base_dev = jax.tree_util.tree_map(lambda a: _put(np.asarray(a), replicated), base)

    if progress is True:
        report = _Progress(sys.stderr)
    elif progress is False or progress is None:
        report = None
    else:
        report = progress

    names = _outputs()
    results = {k: np.empty(n_chunks * c, np.int32 if k == "status" else float) for k in names}
    loaded = computed = computed_points = 0
    t_compute = None
    for i in range(n_chunks):
        lo, hi = i * c, min((i + 1) * c, n)
        path = None if folder is None else _chunk_path(folder, i)
        out = None
        if path is not None and path.exists():
            try:
                out, _ = recorder.load_checkpoint(path, _template(c),
                                                  expect_meta={"sweep_hash": chash, "chunk": i})
            except ValueError as e:  # damaged, or not this sweep's chunk: compute it again
                out = None
                if _is_writer():
                    recorder.set_aside_damaged(path, e, "computing the chunk again")
            else:
                out = {k: np.asarray(v) for k, v in out.items()}
                loaded += 1
        if out is None:
            idx = np.minimum(np.arange(lo, lo + c), n - 1)  # pad by repeating the last point
            x = {k: _put(v[idx], sharded) for k, v in pts.items()}
            t_compute = time.perf_counter() if t_compute is None else t_compute
            res = _chunk(static, mesh, micro, base_dev, x)
            out = {k: _to_host(res[k]) for k in names}
            computed += 1
            computed_points += hi - lo
            if path is not None and _is_writer():
                recorder.save_checkpoint(path, out, {"sweep_hash": chash, "chunk": i,
                                                     "first_point": lo, "stop_point": hi})
        for k in names:
            results[k][lo:lo + c] = out[k]
        if isinstance(report, _Progress):
            elapsed = 0.0 if t_compute is None else time.perf_counter() - t_compute
            report.show(hi, n, computed_points / elapsed if elapsed > 0 else 0.0)
        elif report is not None:
            report(hi, n)
    results = {k: v[:n] for k, v in results.items()}

    dims, shape = layout["dims"], layout["shape"]
    data = {}
    for k in names:
        unit, long = _info(k)
        attrs = {"units": unit, "long_name": long}
        if k == "status":
            attrs = {"units": "1", "long_name": "outcome of the simulation",
                     "flag_values": np.asarray(STATUS_CODES, np.int32),
                     "flag_meanings": " ".join(STATUS_WORDS[s] for s in STATUS_CODES)}
        data[k] = (dims, results[k].reshape(shape), attrs)
    reasons = np.asarray([status_message(s) for s in results["status"]], dtype=str)
    data["reason"] = (dims, reasons.reshape(shape),
                      {"units": "1", "long_name": "meaning of status (ok, or why the point "
                                                  "failed)"})
    coords = {}
    if method == "grid":
        for a in axes:
            unit, long = _info(a.name)
            coords[a.name] = (a.name, layout["coords"][a.name], {"units": unit,
                                                                 "long_name": long})
    else:
        coords["sample"] = ("sample", np.arange(n), {"units": "1",
                                                     "long_name": "Latin-hypercube sample"})
        for a in axes:
            unit, long = _info(a.name)
            coords[a.name] = ("sample", pts[a.name], {"units": unit, "long_name": long,
                                                      "lower": a.lower, "upper": a.upper,
                                                      "scale": a.scale})
    n_failed = int(np.sum(results["status"] != STATUS_OK))
    from .. import __version__

    attrs = {
        "title": "ambujax sweep", "method": method, "road": case.road,
        "road_random": int(case.road.strip().lower().startswith("iso8608")),
        "speed": case.speed, "speed_units": "m/s", "load": case.load,
        "controller": case.controller, "duration": case.duration, "dt": case.dt,
        "time_units": "s", "n_points": n, "n_failed": n_failed, "chunk_size": c,
        "n_chunks": n_chunks, "chunks_loaded": loaded, "chunks_computed": computed,
        "devices": n_dev, "micro_batch": 0 if micro is None else micro,
        "wall_time_s": time.perf_counter() - t_start,
        "sweep_hash": chash,
        "definition": json.dumps({k: v for k, v in definition.items() if k != "points"},
                                 sort_keys=True),
        "ambujax_version": __version__,
    }
    if method == "lhs":
        attrs["seed"] = int(seed)
    return xr.Dataset(data, coords=coords, attrs=attrs)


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
    from ..io import atomic_write_bytes, atomic_write_text

    out = Path(out)
    paths = {"netcdf": out / f"{stem}.nc", "csv": out / f"{stem}.csv"}
    if not _is_writer():
        return paths
    data = ds.to_netcdf(path=None, engine="scipy", format="NETCDF3_64BIT")
    atomic_write_bytes(paths["netcdf"], bytes(data))
    atomic_write_text(paths["csv"], _csv_text(ds))
    return paths


# ------------------------------------------------------------------------------------------------
# Heat maps
# ------------------------------------------------------------------------------------------------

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
                                      label=f"{MARGINS[m][2]} limit ({m} = 0)"))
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
                                          label=f"{MARGINS[m][2]} limit ({m} = 0)"))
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
        from ..report.plots import save_figure

        save_figure(fig, path)
    return fig


# ------------------------------------------------------------------------------------------------
# Configuration files and the command line
# ------------------------------------------------------------------------------------------------

_CONFIG_KEYS = {"sweep"}
_SWEEP_KEYS = {"road", "speed_kmh", "load", "controller", "design", "duration",
               "dt", "method", "samples", "seed", "chunk_size", "metrics", "heatmaps", "axis"}
_AXIS_KEYS = {"name", "values", "lower", "upper", "num", "scale"}
_DEFAULT_PRINT = ("a_w", "vdv", "max_force_cmd", "max_stroke", "margin_force", "margin_stroke")


def load_config(path) -> dict:
    """Read a sweep TOML file (see ``studies/sweep_v0_ca.toml``) and check every key.

    One ``[sweep]`` table — road, speed_kmh (km/h), load, controller (a registry name), design
    (a design file, relative to the config file's folder, or an inline table of values such as
    ``design = {"skyhook.gain" = 5000.0}``), duration (s), dt (s),
    method (``"grid"`` | ``"lhs"``), samples, seed, chunk_size, metrics (names to print),
    heatmaps (metrics to draw over the two axes of a 2-D grid) — and ``[[sweep.axis]]`` entries
    (name, and values = [...] or lower, upper, num, scale). Unknown keys raise `ValueError`
    naming them and the allowed ones.
    """
    from .. import io

    path, cfg = io.read_toml(path)

    def check(section, got, allowed):
        io.check_keys(path, section, got, allowed)

    check("the file", cfg, _CONFIG_KEYS)
    if "sweep" not in cfg or not isinstance(cfg["sweep"], dict):
        raise ValueError(f"{path}: needs a [sweep] table with [[sweep.axis]] entries.")
    sw = cfg["sweep"]
    check("[sweep]", sw, _SWEEP_KEYS)
    axes = sw.get("axis", [])
    if not isinstance(axes, list) or not axes:
        raise ValueError(f"{path}: give at least one [[sweep.axis]] (name, and values or "
                         "lower/upper/num).")
    for i, ax in enumerate(axes):
        check(f"[[sweep.axis]] #{i + 1}", ax, _AXIS_KEYS)
        if "name" not in ax:
            raise ValueError(f"{path}: [[sweep.axis]] #{i + 1} needs a name.")
    for key in ("metrics", "heatmaps"):
        if key in sw and not (isinstance(sw[key], list)
                              and all(isinstance(m, str) for m in sw[key])):
            raise ValueError(f"{path}: [sweep] {key} must be a list of output names.")
    cfg["_base_dir"] = str(path.resolve().parent)
    return cfg


def from_config(cfg: dict) -> dict:
    """The arguments of `sweep` (``case``, ``axes``, ``method``, ``samples``, ``seed``,
    ``chunk_size``) and the printing options (``metrics``, ``heatmaps``) of a loaded config."""
    sw = dict(cfg["sweep"])
    base_dir = Path(cfg.get("_base_dir", "."))
    design = sw.get("design")
    if isinstance(design, dict):
        design = {k: C.numbers_array(f"[sweep] design.{k}", v) for k, v in design.items()}
    elif design is not None:
        if not isinstance(design, str):
            raise ValueError(f"[sweep] design = {design!r} must be a design file (a string) or a "
                             "table of values.")
        design = Path(design)
        if not design.is_absolute():
            design = base_dir / design
    road = sw.get("road", "watt")
    if not isinstance(road, str):
        raise ValueError(f"[sweep] road = {road!r} must be a road spec string (step, watt, "
                         "iso8608:CLASS[:SEED] or FILE.csv).")
    speed_kmh = C.number("[sweep] speed_kmh", sw.get(
        "speed_kmh", 60.0 if road.startswith("iso8608") else 20.0), C.POSITIVE, "km/h")
    case = Case(road=road, speed=speed_kmh / 3.6,
                load=sw.get("load", "nominal"),
                controller=C.choice("[sweep] controller", sw.get("controller", DEFAULT_CONTROLLER),
                                    _controllers.names()), design=design,
                duration=C.number("[sweep] duration", sw.get("duration", 10.0), C.POSITIVE, "s"),
                dt=C.number("[sweep] dt", sw.get("dt", 1e-3), C.POSITIVE, "s"))
    method = C.choice("[sweep] method", sw.get("method", "grid"), METHODS)
    samples = sw.get("samples")
    if samples is not None:
        samples = C.integer("[sweep] samples", samples, low=1)
    chunk_size = sw.get("chunk_size")
    if chunk_size is not None:
        chunk_size = C.integer("[sweep] chunk_size", chunk_size, low=1)
    seed = C.integer("[sweep] seed", sw.get("seed", 0), low=0)
    axes = []
    for i, ax in enumerate(sw["axis"]):
        where = f"[[sweep.axis]] #{i + 1}"
        if not isinstance(ax["name"], str):
            raise ValueError(f"{where}: name = {ax['name']!r} must be a string.")
        kw = {k: v for k, v in ax.items() if k != "name"}
        for key in ("lower", "upper"):
            if key in kw:
                kw[key] = C.number(f"{where} ({ax['name']}) {key}", kw[key])
        if "num" in kw:
            kw["num"] = C.integer(f"{where} ({ax['name']}) num", kw["num"], low=1)
        if "values" in kw:
            if not isinstance(kw["values"], list) or not kw["values"]:
                raise ValueError(f"{where} ({ax['name']}): values = {kw['values']!r} must be a "
                                 "non-empty list of numbers.")
            kw["values"] = tuple(C.number(f"{where} ({ax['name']}) values[{j}]", v)
                                 for j, v in enumerate(kw["values"]))
        axes.append(Axis(ax["name"], **kw))
    heatmaps = tuple(sw.get("heatmaps", ()))
    if heatmaps and (method != "grid" or len(axes) != 2):
        raise ValueError(f"[sweep] heatmaps = {list(heatmaps)} needs a grid over exactly two "
                         f"axes; this sweep is method = {method!r} over {len(axes)} axis(es). "
                         "Remove heatmaps or make it a two-axis grid.")
    known = set(_outputs()) | {"reason"}
    for key in ("metrics", "heatmaps"):
        bad = sorted(set(sw.get(key, [])) - known)
        if bad:
            raise ValueError(f"[sweep] {key}: unknown output(s) {', '.join(bad)}; choose from "
                             f"{', '.join(sorted(known))}.")
    return {"case": case, "axes": axes, "method": method, "samples": samples, "seed": seed,
            "chunk_size": chunk_size, "metrics": tuple(sw.get("metrics", _DEFAULT_PRINT)),
            "heatmaps": heatmaps}
