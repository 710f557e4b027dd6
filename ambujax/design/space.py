"""Design variables, their bounds, and the differentiable map to a vehicle and a controller.

A design is a controller (by its registry name, `ambujax.controllers.registry`) and a set of
named variables, each with documented bounds. The optimizer works on an unconstrained vector
``z`` (a dict name -> array); each variable is mapped into its bounds by a smooth, monotone
transform:

* ``linear``: ``x = lo + (hi − lo) · sigmoid(z)``;
* ``log``: ``x = exp(log lo + (log hi − log lo) · sigmoid(z))`` (for rates and volumes that span
  decades).

Both are differentiable everywhere and never leave the bounds, so no step of the optimizer can
produce a non-physical design.

A variable name is either ``"NAME.FIELD"``, tunable FIELD of the design's controller NAME
(``mrac.lam``, ``skyhook.gain``, ``lqr.force_scale``: the tunables each controller declares in
its `ambujax.controllers.ControllerSpec`), or a path into `ambujax.Params`
(``air_spring.volume``, ``suspension.k_front``, ...): any physical parameter can be promoted to a
design variable by its name (`resolve`).

The default design space (`default_variables`) is the two hardware variables below and the
default tunables of the controller (their bounds, scales and defaults are declared with the
controller; the MRAC's are model.md §6's):

| variable | bounds | scale | why |
|---|---|---|---|
| ``air_spring.volume`` V0 | 2 L – 30 L | log | air spring plus an auxiliary reservoir |
| ``air_spring.damping`` C_a | 1 – 5000 N s/m | log | per AVI unit; 1 (not 0) so that a log scale is possible — any real damper has some damping |
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import controllers as _controllers
from .. import params as P
from .._checks import check_range, is_traced, numbers_array

DEFAULT_CONTROLLER = "mrac"
"""The controller of a design space, a design file and a sweep when none is named."""


def _to_tuple(a):
    return tuple(_to_tuple(x) for x in a) if np.ndim(a) else float(a)


@dataclasses.dataclass(frozen=True)
class Variable:
    """One design variable: its name, bounds (scalars or arrays of its shape), scale, initial
    value and unit (for reports)."""

    name: str
    lower: object
    upper: object
    initial: object
    scale: str = "linear"
    unit: str = ""

    def __post_init__(self):
        # Store numbers as (nested) tuples: a Variable is static data and must be hashable.
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"a design variable needs a name (a string), got {self.name!r}.")
        for f in ("lower", "upper", "initial"):
            v = numbers_array(f"design variable {self.name}: {f}", getattr(self, f))
            object.__setattr__(self, f, float(v) if v.ndim == 0 else _to_tuple(v))
        if self.scale not in _controllers.registry.SCALES:
            raise ValueError(f"design variable {self.name}: scale {self.scale!r} must be "
                             "'linear' or 'log'.")
        lo, hi, x0 = (np.asarray(v, float) for v in (self.lower, self.upper, self.initial))
        for f, v in (("lower", lo), ("upper", hi)):
            if v.ndim and v.shape != x0.shape:
                raise ValueError(f"design variable {self.name}: {f} has shape {v.shape}, the "
                                 f"initial value {x0.shape}; give a scalar bound or one of "
                                 "the variable's shape.")
        lo, hi = np.broadcast_to(lo, x0.shape), np.broadcast_to(hi, x0.shape)
        if not np.all(hi > lo):
            raise ValueError(f"design variable {self.name}: upper bound must exceed lower bound.")
        if self.scale == "log" and not np.all(lo > 0):
            raise ValueError(f"design variable {self.name}: a log-scaled variable needs a "
                             "positive lower bound.")
        if not (np.all(x0 > lo) and np.all(x0 < hi)):
            raise ValueError(f"design variable {self.name}: initial value {x0.tolist()} must lie "
                             f"strictly inside its bounds [{lo.tolist()}, {hi.tolist()}].")

    @property
    def shape(self):
        return np.shape(self.initial)

    def _unit_interval(self, x):
        lo = jnp.broadcast_to(jnp.asarray(self.lower, float), self.shape)
        hi = jnp.broadcast_to(jnp.asarray(self.upper, float), self.shape)
        if self.scale == "log":
            return (jnp.log(x) - jnp.log(lo)) / (jnp.log(hi) - jnp.log(lo))
        return (x - lo) / (hi - lo)

    def to_value(self, z):
        """Unconstrained ``z`` -> value inside the bounds."""
        lo = jnp.broadcast_to(jnp.asarray(self.lower, float), self.shape)
        hi = jnp.broadcast_to(jnp.asarray(self.upper, float), self.shape)
        s = jax.nn.sigmoid(z)
        if self.scale == "log":
            return jnp.exp(jnp.log(lo) + (jnp.log(hi) - jnp.log(lo)) * s)
        return lo + (hi - lo) * s

    def to_unconstrained(self, x):
        """Value inside the bounds -> unconstrained ``z`` (the inverse of `to_value`)."""
        u = self._unit_interval(jnp.asarray(x, float))
        return jnp.log(u) - jnp.log1p(-u)


def _hardware(name, lower, upper, initial, scale):
    return Variable(name, lower, upper, initial, scale, P.field_info(name)["unit"])


def hardware_variables(params: P.Params | None = None) -> tuple[Variable, ...]:
    """The hardware variables of every default design space (see the module table), starting at
    the values of `params` (default: the paper's)."""
    params = P.Params() if params is None else params
    return (
        _hardware("air_spring.volume", 0.002, 0.030, float(params.air_spring.volume), "log"),
        _hardware("air_spring.damping", 1.0, 5000.0, max(float(params.air_spring.damping), 2.0),
                  "log"),
    )


def controller_variable(controller: str, tunable) -> Variable:
    """The design variable ``"controller.FIELD"`` of a controller's `Tunable`."""
    return Variable(f"{controller}.{tunable.name}", tunable.lower, tunable.upper,
                    tunable.default, tunable.scale, tunable.unit)


def default_variables(params: P.Params | None = None, controller: str = DEFAULT_CONTROLLER,
                      **options) -> tuple[Variable, ...]:
    """The default design variables: the hardware variables and the controller's default
    tunables, starting at the paper's design (or at `params`' hardware); `options` are the
    controller's design-space options (the MRAC's ``preview_lags``: lags per input of its
    front-to-rear preview bank, 0 by default)."""
    spec = _controllers.get(controller)
    return hardware_variables(params) + tuple(controller_variable(spec.name, t)
                                              for t in spec.design_tunables(**options))


def resolve(name: str, controller: str = DEFAULT_CONTROLLER) -> tuple[str, str]:
    """What a variable (or sweep axis) name sets: ``("controller", FIELD)`` for a tunable
    ``"controller.FIELD"`` of the design's `controller`, ``("param", name)`` for a path into
    `ambujax.Params`. Raises `ValueError` naming the valid kinds (and, for another registered
    controller's tunable, the controller the design has)."""
    if not isinstance(name, str):
        raise ValueError(f"a design variable name must be a string, got {name!r}.")
    prefix, _, field = name.partition(".")
    if prefix in _controllers.names():
        if prefix != controller:
            own = ", ".join(f"{controller}.{t.name}" for t in
                            _controllers.get(controller).tunables) or "none"
            raise ValueError(f"{name!r} is a tunable of the controller {prefix!r}, but the "
                             f"controller here is {controller!r}; select {prefix!r} (controller "
                             f"= \"{prefix}\") or use the tunables of {controller!r} ({own}).")
        _controllers.get(controller).tunable(field)  # raises, listing the tunables
        return "controller", field
    if name in P.leaf_names():
        return "param", name
    spec = _controllers.get(controller)
    tunables = ", ".join(f"{controller}.{t.name}" for t in spec.tunables) or "none"
    raise ValueError(f"unknown design variable {name!r}: neither a tunable of the controller "
                     f"{controller!r} ({tunables}) nor a path into ambujax.Params (e.g. "
                     "'air_spring.volume', 'suspension.k_front').")


class DesignSpace(eqx.Module):
    """The design variables (static description), the controller and the fixed parts of the
    design."""

    variables: tuple = eqx.field(static=True)
    base: P.Params
    """Physical parameters the design starts from (the nominal load)."""
    controller_name: str = eqx.field(static=True, default=DEFAULT_CONTROLLER)
    """Registry name of the design's controller (`ambujax.controllers.get`)."""

    def __check_init__(self):
        names = [v.name for v in self.variables]
        if len(set(names)) != len(names):
            raise ValueError(f"design variables must have distinct names; got {names}.")
        spec = _controllers.get(self.controller_name)
        settings = {}
        for v in self.variables:
            kind, target = resolve(v.name, spec.name)
            if kind == "controller":
                settings[target] = np.asarray(v.initial, float)
            else:
                leaf = P.get_path(self.base, v.name)
                if jnp.shape(leaf) != v.shape:
                    raise ValueError(f"design variable {v.name!r} has shape {v.shape}, the "
                                     f"parameter has shape {jnp.shape(leaf)}.")
        if settings and not is_traced(self.base):
            try:  # the controller's own constructor checks the settings' shapes
                spec.make(self.base, settings)
            except (ValueError, TypeError) as e:
                shapes = ", ".join(f"{spec.name}.{k} {np.shape(x)}" for k, x in settings.items())
                raise ValueError(f"the controller variables ({shapes}) do not make a "
                                 f"{spec.cls.__name__}: {e}") from None

    @property
    def spec(self):
        """The `ControllerSpec` of the design's controller."""
        return _controllers.get(self.controller_name)

    def _split(self):
        ctrl, phys = [], []
        for v in self.variables:
            (ctrl if resolve(v.name, self.controller_name)[0] == "controller" else phys).append(v)
        return ctrl, phys

    def check(self, loads=("nominal",), dt: float | None = None, config: str = "isolated"):
        """Check, on concrete values, that every design in the space is a physical vehicle.

        A physical design variable is set to its lower bound, its upper bound and its initial
        value in turn (the others at their initial values), and then all of them to their lower
        and to their upper bounds together; each such vehicle, with each of the `loads`, must
        pass `ambujax.params.validate` and (with `dt`) the dt rule (`ambujax.validation`). The
        variables' transforms are monotone and every single-field rule is an interval, so this
        covers every design in between. A controller variable is checked against its tunable's
        allowed range (`ambujax.controllers.Tunable.rule`) at its bounds and initial value.
        Raises `ValueError` naming the variable, the value and the rule it breaks.
        """
        from .. import validation as V

        ends = (("lower bound", "lower"), ("upper bound", "upper"), ("initial value", "initial"))
        controller, physical = self._split()
        for v in controller:
            t = self.spec.tunable(resolve(v.name, self.controller_name)[1])
            for label, attr in ends:
                try:
                    check_range(v.name, np.asarray(getattr(v, attr), float), t.rule, t.unit)
                except ValueError as e:
                    raise ValueError(f"design variable {v.name}: its {label} is not allowed: "
                                     f"{e} Change its bounds.") from None
        cases = [(f"{v.name} at its {label} {np.asarray(getattr(v, attr)).tolist()}",
                  {v.name: getattr(v, attr)}) for v in physical for label, attr in ends]
        if len(physical) > 1:
            cases += [(f"every hardware variable at its {label}",
                       {v.name: getattr(v, attr) for v in physical}) for label, attr in ends[:2]]
        initial = {v.name: v.initial for v in physical}
        for label, values in cases:
            p = self.base
            for name, x in {**initial, **values}.items():
                p = P.set_path(p, name, jnp.asarray(x, float))
            for load in loads:
                ride = P.load_case(load, p)
                try:
                    P.validate(ride)
                    if dt is not None:
                        V.check_dt(ride, config, dt)
                except ValueError as e:
                    raise ValueError(f"design space: with {label} ({load} load) the vehicle is not "
                                     f"physical: {e} Change the bounds of that design "
                                     "variable.") from None
        return self

    def initial(self) -> dict:
        """The unconstrained vector of the initial design."""
        return {v.name: v.to_unconstrained(v.initial) for v in self.variables}

    def values(self, z: dict) -> dict:
        """Physical values of the design variables (name -> array)."""
        return {v.name: v.to_value(z[v.name]) for v in self.variables}

    def params_of(self, values: dict, base: P.Params | None = None) -> P.Params:
        """The physical parameters (nominal load) of a design given by its physical `values`
        (name -> array), on `base` (default: the space's)."""
        p = self.base if base is None else base
        for v in self.variables:
            if resolve(v.name, self.controller_name)[0] == "param":
                p = P.set_path(p, v.name, values[v.name])
        return p

    def controller_of(self, values: dict, base: P.Params | None = None, defaults=None):
        """The controller of a design given by its physical `values`, designed on the design's
        nominal parameters (`params_of`); tunables that are not variables take `defaults`
        (name -> value) or else the controller's declared defaults."""
        settings = dict(defaults or {})
        for v in self.variables:
            kind, target = resolve(v.name, self.controller_name)
            if kind == "controller":
                settings[target] = values[v.name]
        return self.spec.make(self.params_of(values, base), settings)

    def without_adaptation(self, z: dict):
        """Design `z` with its adaptation off: ``(params, controller)`` of the same vehicle and
        controller with every adaptation rate (`ambujax.controllers.mrac.RATES`, whether a
        design variable or at its default) 0 — the fixed controller the adaptive one adapts
        around (for a baseline + MRAC augmentation, the baseline alone). `ValueError` if the
        controller has no adaptation rates."""
        from ..controllers.mrac import RATES

        rates = [t for t in self.spec.tunables if t.name in RATES]
        if not rates:
            raise ValueError(f"the controller {self.controller_name!r} has no adaptation rates "
                             f"({', '.join(RATES)}); only an adaptive controller (mrac, "
                             "sof_mrac, ...) can be ridden with its adaptation off.")
        values = self.values(z)
        variables = {resolve(v.name, self.controller_name)[1]: v.name for v in self.variables}
        defaults = {}
        for t in rates:
            if t.name in variables:
                values[variables[t.name]] = jnp.zeros_like(values[variables[t.name]])
            else:
                defaults[t.name] = np.zeros(np.shape(t.default))
        return self.params_of(values), self.controller_of(values, defaults=defaults)

    def params(self, z: dict) -> P.Params:
        """The physical parameters of design `z` (nominal load)."""
        return self.params_of(self.values(z))

    def controller(self, z: dict, defaults: dict | None = None):
        """The controller of design `z`, designed on the design's nominal parameters."""
        return self.controller_of(self.values(z), defaults=defaults)

    def from_values(self, values: dict) -> dict:
        """The unconstrained vector of a design given by physical values (name -> value); a
        variable missing from `values` keeps its initial value. Raises on unknown names and on
        values outside the bounds (the open interval)."""
        known = {v.name: v for v in self.variables}
        unknown = sorted(set(values) - set(known))
        if unknown:
            raise ValueError(f"design values for unknown variables {unknown}; this design space "
                             f"has {sorted(known)}.")
        z = self.initial()
        for name, x in values.items():
            v = known[name]
            x = np.asarray(x, float)
            if x.shape != v.shape:
                raise ValueError(f"design value of {name!r} has shape {x.shape}, expected "
                                 f"{v.shape}.")
            lo = np.broadcast_to(np.asarray(v.lower, float), v.shape)
            hi = np.broadcast_to(np.asarray(v.upper, float), v.shape)
            if not (np.all(x > lo) and np.all(x < hi)):
                raise ValueError(f"design value of {name!r} = {x.tolist()} is not strictly "
                                 f"inside its bounds [{lo.tolist()}, {hi.tolist()}].")
            z[name] = v.to_unconstrained(x)
        return z

    def describe(self, z: dict) -> dict:
        """Plain-Python values with their units and bounds, for reports and TOML/JSON files."""
        vals = self.values(z)
        out = {}
        for v in self.variables:
            out[v.name] = {"value": np.asarray(vals[v.name]).tolist(), "unit": v.unit,
                           "lower": np.asarray(v.lower).tolist(),
                           "upper": np.asarray(v.upper).tolist(), "scale": v.scale}
        return out


def design_space(variables=None, base: P.Params | None = None,
                 controller: str = DEFAULT_CONTROLLER) -> DesignSpace:
    """A `DesignSpace` of `controller` over `variables` (default: `default_variables`) starting
    from `base`."""
    base = P.Params() if base is None else base
    variables = (default_variables(base, controller) if variables is None
                 else tuple(variables))
    return DesignSpace(variables=variables, base=base, controller_name=controller)
