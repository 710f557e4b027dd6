"""The controller registry: the one place the tools look controllers up.

Each controller declares, next to its class, a `ControllerSpec`: its registry name, the class,
how to build it from the model (``build(params, **settings)``, the parameters being what the
designer believes in — the nominal load), and its **tunables** (`Tunable`): the settings the
design tools may vary, each with its default, its optimizer bounds and scale, its allowed range,
its unit and a short label. `register` adds the spec. From then on the controller is known by
name to

- the design space (`ambujax.design`): a variable ``"NAME.FIELD"`` sets tunable FIELD of the
  controller NAME, and ``[optimize] controller = "NAME"`` in a design file selects it, its
  tunables becoming the default controller variables;
- sweeps (axes ``"NAME.FIELD"``, ``"NAME.FIELD[i]"``), sensitivity reports, benchmarks and the
  command line (``ambujax simulate --controller NAME --set NAME.FIELD=VALUE``).

A controller defined outside the package works with all of them once registered::

    class Bang(ambujax.Controller):
        gain: jax.Array = 100.0
        def init(self, dt): return ()
        def step(self, state, meas, dt): return -self.gain * meas.comp_velocity, state

    ambujax.controllers.register(ambujax.controllers.ControllerSpec(
        name="bang", cls=Bang, build=lambda params, gain: Bang(gain),
        tunables=(Tunable("gain", 100.0, 1.0, 1e4, "log", "N s/m", "damping gain"),)))

`build` receives every tunable by its name (the defaults where a design does not set them) and
must work with traced values (it runs inside the compiled, differentiated evaluation), so it
builds the controller with array operations only.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

from .._checks import FINITE, Range, check_range, numbers_array
from .base import Controller

SCALES = ("linear", "log")
"""How a tunable is mapped into its bounds by the optimizer (`ambujax.design.Variable`)."""


def _tuple(a):
    return tuple(_tuple(x) for x in a) if np.ndim(a) else float(a)


@dataclasses.dataclass(frozen=True)
class Tunable:
    """One tunable setting of a controller.

    - `name`: the controller's keyword (and field) it sets.
    - `default`: its value when a design does not set it (a number or nested list; its shape is
      the variable's shape in the default design space).
    - `lower`, `upper`: the optimizer's bounds (scalars or arrays of the default's shape); the
      default lies strictly inside.
    - `scale`: ``"linear"`` or ``"log"`` (log for rates and gains that span decades).
    - `unit`: SI unit; ``"a | b"`` when the last axis has blocks of different units (then
      `element_units` says which entry has which).
    - `label`: a short description for reports and axis labels.
    - `rule`: the allowed range of any value (wider than the bounds: what the controller accepts
      at all); checked on concrete values by the design space and by sweeps.
    - `in_space`: whether it is a variable of the controller's default design space.
    - `element_units`: optional ``shape -> list of units`` (one per element, C order).
    """

    name: str
    default: object
    lower: object
    upper: object
    scale: str = "linear"
    unit: str = "-"
    label: str = ""
    rule: Range = FINITE
    in_space: bool = True
    element_units: Callable | None = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ValueError(f"a tunable needs a name that is a Python identifier, got "
                             f"{self.name!r}.")
        for f in ("default", "lower", "upper"):
            v = numbers_array(f"tunable {self.name}: {f}", getattr(self, f))
            object.__setattr__(self, f, float(v) if v.ndim == 0 else _tuple(v))
        if self.scale not in SCALES:
            raise ValueError(f"tunable {self.name}: scale {self.scale!r} must be one of "
                             f"{', '.join(SCALES)}.")
        lo, hi, x0 = (np.asarray(getattr(self, f), float) for f in ("lower", "upper", "default"))
        lo, hi = np.broadcast_to(lo, x0.shape), np.broadcast_to(hi, x0.shape)
        if not (np.all(lo < x0) and np.all(x0 < hi)):
            raise ValueError(f"tunable {self.name}: default {x0.tolist()} must lie strictly "
                             f"inside its bounds [{lo.tolist()}, {hi.tolist()}].")
        if self.scale == "log" and not np.all(lo > 0):
            raise ValueError(f"tunable {self.name}: a log scale needs a positive lower bound.")
        for f, v in (("lower", lo), ("upper", hi)):
            check_range(f"tunable {self.name}: {f}", v, self.rule, self.unit,
                        "Its bounds must lie inside the range the controller accepts.")

    @property
    def shape(self) -> tuple:
        return np.shape(self.default)

    def units(self, shape) -> list:
        """The unit of every element of a value of `shape` (C order)."""
        n = int(np.prod(shape)) if shape else 1
        if self.element_units is not None:
            return list(self.element_units(tuple(shape)))
        return [self.unit] * n


@dataclasses.dataclass(frozen=True)
class ControllerSpec:
    """A registered controller (see the module docstring).

    - `name`: its registry name (the prefix of its variables, ``"NAME.FIELD"``).
    - `cls`: its class (a `ambujax.Controller`).
    - `build`: ``build(params, **settings) -> controller``: the controller designed on the
      nominal parameters `params`, with every tunable given by name.
    - `tunables`: its `Tunable` settings.
    - `summary`: one line for listings and reports.
    - `space`: optional ``space(**options) -> tuple of Tunable``: the tunables of its default
      design space under design-file options (the MRAC's ``preview_lags``); without it, the
      tunables with ``in_space``.
    - `options`: the option names `space` accepts.
    """

    name: str
    cls: type
    build: Callable
    tunables: tuple = ()
    summary: str = ""
    space: Callable | None = None
    options: tuple = ()

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ValueError(f"a controller's registry name must be a Python identifier, got "
                             f"{self.name!r}.")
        if not (isinstance(self.cls, type) and issubclass(self.cls, Controller)):
            raise TypeError(f"controller {self.name!r}: cls must be a subclass of "
                            f"ambujax.Controller, got {self.cls!r}.")
        if not callable(self.build):
            raise TypeError(f"controller {self.name!r}: build must be callable "
                            "(params, **settings) -> controller.")
        object.__setattr__(self, "tunables", tuple(self.tunables))
        names = [t.name for t in self.tunables]
        if len(set(names)) != len(names) or not all(isinstance(t, Tunable)
                                                    for t in self.tunables):
            raise ValueError(f"controller {self.name!r}: tunables must be Tunable objects with "
                             f"distinct names; got {names}.")

    def tunable(self, field: str) -> Tunable:
        """The tunable `field`; `ValueError` listing the controller's tunables if unknown."""
        for t in self.tunables:
            if t.name == field:
                return t
        have = ", ".join(f"{self.name}.{t.name}" for t in self.tunables) or "none"
        raise ValueError(f"the controller {self.name!r} has no tunable {field!r}; its tunables: "
                         f"{have}.")

    def defaults(self) -> dict:
        """Every tunable's default value (name -> numpy array)."""
        return {t.name: np.asarray(t.default, float) for t in self.tunables}

    def design_tunables(self, **options) -> tuple:
        """The tunables of the default design space (under `options`, see `space`)."""
        unknown = sorted(set(options) - set(self.options))
        if unknown:
            raise ValueError(f"controller {self.name!r} takes no option(s) {', '.join(unknown)}"
                             f"{'; it takes ' + ', '.join(self.options) if self.options else ''}.")
        if self.space is not None:
            return tuple(self.space(**options))
        return tuple(t for t in self.tunables if t.in_space)

    def make(self, params, settings: dict | None = None) -> Controller:
        """The controller designed on `params`, its tunables from `settings` (name -> value)
        over the defaults. Unknown setting names raise `ValueError`."""
        settings = dict(settings or {})
        for name in settings:
            self.tunable(name)
        return self.build(params, **{**self.defaults(), **settings})


_REGISTRY: dict = {}


def register(spec: ControllerSpec, *, replace: bool = False) -> ControllerSpec:
    """Add `spec` to the registry (``replace=True`` to redefine a name). A name that is a field
    of `ambujax.Params` is refused: variable names would be ambiguous."""
    from .. import params as P

    if not isinstance(spec, ControllerSpec):
        raise TypeError(f"register takes a ControllerSpec, got {type(spec).__name__}.")
    if spec.name in P.Params.__dataclass_fields__:
        raise ValueError(f"controller name {spec.name!r} is a field of ambujax.Params; choose "
                         "another name.")
    if spec.name in _REGISTRY and not replace and _REGISTRY[spec.name] is not spec:
        raise ValueError(f"a controller named {spec.name!r} is already registered "
                         f"({_REGISTRY[spec.name].cls.__name__}); pass replace=True to redefine "
                         "it.")
    _REGISTRY[spec.name] = spec
    return spec


def unregister(name: str) -> None:
    """Remove the controller `name` from the registry (for controllers registered for a while,
    e.g. in a test)."""
    _REGISTRY.pop(name, None)


def get(name: str) -> ControllerSpec:
    """The `ControllerSpec` registered as `name`; `ValueError` listing the names if unknown."""
    if not isinstance(name, str) or name not in _REGISTRY:
        raise ValueError(f"unknown controller {name!r}; the registered controllers are "
                         f"{', '.join(names())}.")
    return _REGISTRY[name]


def names() -> tuple:
    """The registered controllers' names, in registration order."""
    return tuple(_REGISTRY)
