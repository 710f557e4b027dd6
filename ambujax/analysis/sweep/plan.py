"""The definition of a sweep: its case, its axes and the table of points.

An axis name resolves to a path into `ambujax.Params`, a registered controller's tunable, the
speed or an added mass (the grammar is described in `ambujax.analysis.sweep`); every value is
checked on the case's vehicle before anything is computed.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
from typing import Mapping

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ... import _checks as C
from ... import params as P
from ... import road as R
from ... import validation as _validation
from ... import controllers as _controllers
from ...design import CONSTRAINTS, DEFAULT_CONTROLLER, design_space, read_design, resolve
from ...simulation import METRICS


METHODS = ("grid", "lhs")
"""Ways of placing the points: a Cartesian grid or a Latin hypercube."""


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
    reserved = {"sample"} | set(METRICS) | {c.margin for c in CONSTRAINTS} | {"status", "reason"}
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
    road = R.with_track(R.parse_road(case.road), params.geometry.track)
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
        carried = float(np.sum(P.load_case(case.load, base.params).compartment.payload_mass))
        if values.max() + carried > P.PAYLOAD_RATING:
            raise ValueError(
                f"sweep axis {spec.name!r}: {values.max():g} kg added to the {carried:g} kg the "
                f"{case.load!r} load carries is not plausible: the payloads must add up to at "
                f"most the compartment's rated payload, PAYLOAD_RATING = {P.PAYLOAD_RATING:g} kg "
                "(a typo, or check the units: kg).")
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
                raise ValueError(f"sweep axis {spec.name!r}: the value {float(v)!r} is not "
                                 f"physical: {e}") from None


# ------------------------------------------------------------------------------------------------
# The table of points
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


