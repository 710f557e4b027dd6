"""Design variables, their bounds, and the differentiable map to a vehicle and a controller.

A design is a set of named variables, each with documented bounds. The optimizer works on an
unconstrained vector ``z`` (a dict name -> array); each variable is mapped into its bounds by a
smooth, monotone transform:

* ``linear``: ``x = lo + (hi − lo) · sigmoid(z)``;
* ``log``: ``x = exp(log lo + (log hi − log lo) · sigmoid(z))`` (for rates and volumes that span
  decades).

Both are differentiable everywhere and never leave the bounds, so no step of the optimizer can
produce a non-physical design.

Variable names are either controller settings (``mrac.lam``, ``mrac.zeta``, ``mrac.k_ff``,
``mrac.gamma_x``, ``mrac.gamma_r``, ``mrac.gamma_theta``) or paths into `ambujax.Params`
(``air_spring.volume``, ``air_spring.damping``, ``suspension.k_front``, ...): any physical
parameter can be promoted to a design variable by its name.

Default bounds (model.md §6):

| variable | bounds | scale | why |
|---|---|---|---|
| ``air_spring.volume`` V0 | 2 L – 30 L | log | air spring plus an auxiliary reservoir |
| ``air_spring.damping`` C_a | 1 – 5000 N s/m | log | per AVI unit; 1 (not 0) so that a log scale is possible — any real damper has some damping |
| ``mrac.lam`` λ (3,) | 2π·0.1 – 2π·3 rad/s | log | reference-model natural frequency per axis |
| ``mrac.zeta`` ζ_r (3,) | 0.3 – 3 | log | reference-model damping per axis |
| ``mrac.k_ff`` (3, 6 + 2N) | ±20 1/s (body velocity, preview lags), ±2 (body acceleration) | linear | feedforward of the measured mount motion and of the optional front-to-rear preview bank (N lags per input, 0 by default), coupled across axes |
| ``mrac.preview_pole`` (only with N > 0) | 2π·0.2 – 2π·10 rad/s | log | pole of the preview bank's lags (its k-th kernel peaks after (k − 1)/a s) |
| ``mrac.gamma_*`` | 1e4 – 1e8 | log | adaptation rates Γ_x, Γ_r, Γ_Θ |
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import params as P
from ._checks import numbers_array
from .controllers import MRAC

CONTROLLER_VARIABLES = ("lam", "zeta", "k_ff", "preview_pole", "gamma_x", "gamma_r",
                        "gamma_theta")
N_PREVIEW = 0
"""Lags per input of the MRAC's front-to-rear preview bank in the default design space (0: no
bank). With 4 lags the Watt-hump-only problem improved (a_w reduction 80.7 % against 75.3 %
after 150 Adam iterations), but on the default six-scenario problem 150 iterations ended at a
higher objective (0.132 against 0.124) with the 24 extra variables, so the bank is opt-in:
``[optimize] preview_lags = 4`` in a design file, or ``default_variables(n_preview=4)``."""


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
        if self.scale not in ("linear", "log"):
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


def _k_ff_bounds(n_preview=N_PREVIEW):
    hi = np.concatenate([np.full((3, 3), 20.0), np.full((3, 3), 2.0),
                         np.full((3, 2 * n_preview), 20.0)], axis=1)
    return -hi, hi


def default_variables(params: P.Params | None = None, n_preview: int = N_PREVIEW
                      ) -> tuple[Variable, ...]:
    """The default design variables, starting at the paper's design (see the module table);
    `n_preview` lags per input in the MRAC's front-to-rear preview bank (0: none)."""
    params = P.Params() if params is None else params
    lo_ff, hi_ff = _k_ff_bounds(n_preview)
    two_pi = 2 * math.pi
    return (
        Variable("air_spring.volume", 0.002, 0.030, float(params.air_spring.volume), "log", "m³"),
        Variable("air_spring.damping", 1.0, 5000.0, max(float(params.air_spring.damping), 2.0),
                 "log", "N s/m"),
        Variable("mrac.lam", two_pi * 0.1, two_pi * 3.0, np.full(3, two_pi * 0.5), "log", "rad/s"),
        Variable("mrac.zeta", 0.3, 3.0, np.full(3, 1.0), "log", "-"),
        Variable("mrac.k_ff", lo_ff, hi_ff, np.zeros((3, 6 + 2 * n_preview)), "linear",
                 "1/s | -"),
        *((Variable("mrac.preview_pole", two_pi * 0.2, two_pi * 10.0, two_pi * 2.0, "log",
                    "rad/s"),) if n_preview else ()),
        Variable("mrac.gamma_x", 1e4, 1e8, 3e6, "log", "-"),
        Variable("mrac.gamma_r", 1e4, 1e8, 3e6, "log", "-"),
        Variable("mrac.gamma_theta", 1e4, 1e8, 3e6, "log", "-"),
    )


def _mrac_shapes(k_ff_shape) -> dict:
    """The shapes each MRAC setting may have as a design variable (`MRAC.from_params`), given
    the feedforward's shape ``(3, 6 + 2 N)`` (N preview lags per input)."""
    n_r = k_ff_shape[1] if len(k_ff_shape) == 2 else 6
    k_ff_ok = len(k_ff_shape) == 2 and k_ff_shape[0] == 3 and n_r >= 6 and n_r % 2 == 0
    return {"lam": ((), (3,)), "zeta": ((), (3,)),
            "k_ff": ((tuple(k_ff_shape),) if k_ff_ok else ((3, 6), "(3, 6 + 2 N)")),
            "preview_pole": ((),), "gamma_x": ((), (6,)), "gamma_r": ((), (n_r,)),
            "gamma_theta": ((),)}


def _param_path(name):
    parts = name.split(".")

    def get(p):
        for part in parts:
            p = getattr(p, part)
        return p

    return get


class DesignSpace(eqx.Module):
    """The design variables (static description) and the fixed parts of the design."""

    variables: tuple = eqx.field(static=True)
    base: P.Params
    """Physical parameters the design starts from (the nominal load)."""

    def __check_init__(self):
        names = [v.name for v in self.variables]
        if len(set(names)) != len(names):
            raise ValueError(f"design variables must have distinct names; got {names}.")
        k_ff_shape = next((v.shape for v in self.variables if v.name == "mrac.k_ff"), (3, 6))
        for v in self.variables:
            if v.name.startswith("mrac."):
                if v.name[5:] not in CONTROLLER_VARIABLES:
                    raise ValueError(
                        f"unknown controller variable {v.name!r}; choose from "
                        f"{', '.join('mrac.' + n for n in CONTROLLER_VARIABLES)}.")
                allowed = _mrac_shapes(k_ff_shape)[v.name[5:]]
                if v.shape not in allowed:
                    raise ValueError(f"design variable {v.name!r} has shape {v.shape}; the MRAC "
                                     f"takes {' or '.join(map(str, allowed))}.")
            else:
                try:
                    leaf = _param_path(v.name)(self.base)
                except AttributeError:
                    raise ValueError(
                        f"unknown design variable {v.name!r}: not a path into ambujax.Params "
                        "(e.g. 'air_spring.volume', 'suspension.k_front') nor 'mrac.<setting>'."
                    ) from None
                if not isinstance(leaf, jax.Array) or jnp.shape(leaf) != v.shape:
                    raise ValueError(f"design variable {v.name!r} has shape {v.shape}, the "
                                     f"parameter has shape {jnp.shape(leaf)}.")

    def check(self, loads=("nominal",), dt: float | None = None, config: str = "isolated"):
        """Check, on concrete values, that every design in the space is a physical vehicle.

        A physical design variable is set to its lower bound, its upper bound and its initial
        value in turn (the others at their initial values), and then all of them to their lower
        and to their upper bounds together; each such vehicle, with each of the `loads`, must
        pass `ambujax.params.validate` and (with `dt`) the dt rule (`ambujax.validation`). The
        variables' transforms are monotone and every single-field rule is an interval, so this
        covers every design in between. A controller setting (``mrac.*``) is checked against
        its allowed range (`ambujax.controllers.mrac.SETTING_RULES`) at its bounds and initial
        value. Raises `ValueError` naming the variable, the value and the rule it breaks.
        """
        from . import validation as V
        from ._checks import check_range
        from .controllers.mrac import SETTING_RULES

        ends = (("lower bound", "lower"), ("upper bound", "upper"), ("initial value", "initial"))
        physical = [v for v in self.variables if not v.name.startswith("mrac.")]
        for v in self.variables:
            if v.name.startswith("mrac."):
                rule, unit = SETTING_RULES[v.name[5:]]
                for label, attr in ends:
                    try:
                        check_range(v.name, np.asarray(getattr(v, attr), float), rule, unit)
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
                p = eqx.tree_at(_param_path(name), p, jnp.asarray(x, float))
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

    def params(self, z: dict) -> P.Params:
        """The physical parameters of design `z` (nominal load)."""
        vals = self.values(z)
        p = self.base
        for v in self.variables:
            if not v.name.startswith("mrac."):
                p = eqx.tree_at(_param_path(v.name), p, vals[v.name])
        return p

    def controller(self, z: dict, defaults: dict | None = None) -> MRAC:
        """The MRAC of design `z`, designed on the design's nominal parameters."""
        vals = self.values(z)
        kw = {"lam": 2 * math.pi * 0.5, "zeta": 1.0, "gamma_x": 3e6, "gamma_r": 3e6,
              "gamma_theta": 3e6}
        kw.update(defaults or {})
        for v in self.variables:
            if v.name.startswith("mrac."):
                kw[v.name[5:]] = vals[v.name]
        if "k_ff" in kw:  # the preview bank's size follows from the feedforward's columns
            kw.setdefault("n_preview", (np.shape(kw["k_ff"])[1] - 6) // 2)
        return MRAC.from_params(self.params(z), **kw)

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


def design_space(variables=None, base: P.Params | None = None) -> DesignSpace:
    """A `DesignSpace` over `variables` (default: `default_variables`) starting from `base`."""
    base = P.Params() if base is None else base
    variables = default_variables(base) if variables is None else tuple(variables)
    return DesignSpace(variables=variables, base=base)


def read_design(path) -> dict:
    """Physical design values (name -> numpy array) from a design file written by
    ``ambujax optimize``: ``design.toml`` (one ``[variables."name"]`` table with a ``value`` per
    variable) or ``design.json`` (its ``"design"`` entry). Use `DesignSpace.from_values` to turn
    them into the optimizer's vector."""
    import json
    import tomllib
    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"design file {path} does not exist.")
    if path.suffix == ".toml":
        data = tomllib.loads(path.read_text()).get("variables", {})
    elif path.suffix == ".json":
        data = json.loads(path.read_text())
        data = data.get("design", data)
    else:
        raise ValueError(f"design file {path}: use a .toml or .json file written by "
                         "'ambujax optimize'.")
    out = {}
    for name, d in data.items():
        if not isinstance(d, dict) or "value" not in d:
            raise ValueError(f"design file {path}: variable {name!r} has no 'value'.")
        try:
            out[name] = np.asarray(d["value"], float)
        except (TypeError, ValueError):
            raise ValueError(f"design file {path}: variable {name!r} has value {d['value']!r}; "
                             "it must be a number or a list of numbers.") from None
        if not np.all(np.isfinite(out[name])):
            raise ValueError(f"design file {path}: variable {name!r} = {out[name].tolist()} is "
                             "not finite.")
    if not out:
        raise ValueError(f"design file {path} holds no design variables.")
    # A design file describes a whole design: a default variable it lacks would silently take
    # the paper's value, so it is refused.
    k_ff = out.get("mrac.k_ff")
    lags = (k_ff.shape[1] - 6) // 2 if k_ff is not None and k_ff.ndim == 2 else 0
    missing = sorted({v.name for v in default_variables(n_preview=max(lags, 0))} - set(out))
    if missing:
        raise ValueError(f"design file {path} lacks the design variable(s) {', '.join(missing)}; "
                         "a design file written by 'ambujax optimize' lists every variable. Add "
                         "them (with their values) rather than let them default silently.")
    return out
