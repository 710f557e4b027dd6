"""The primitives of ambujax's input validation: allowed ranges and the checks that use them.

Every number a user gives (a parameter, a gain, a speed, a setting in a TOML file) is checked on
its concrete value before any compute, by one of the functions here, and a bad one raises
`ValueError` naming the field, the value and what is allowed. Non-finite numbers (NaN, ±inf) are
refused everywhere. The rules of `ambujax.Params` sit on its fields (`eqx.field(metadata=...)`,
see `ambujax.params`); `ambujax.validation` applies them, with the rules that span several
fields, to whole rides.

A value that is a JAX tracer cannot be checked here (its value is not known while tracing);
functions that may see one say what they do instead (the simulator turns a traced parameter
that breaks a rule into a failed ride, `ambujax.simulation.STATUS_INVALID`).
"""

from __future__ import annotations

import dataclasses
import numbers

import jax
import jax.numpy as jnp
import numpy as np


@dataclasses.dataclass(frozen=True)
class Range:
    """An allowed interval of a number: ``low < x`` or ``low ≤ x``, ``x ≤ high`` or ``x < high``;
    `None` leaves a side open. Every allowed value is finite."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False

    def bad(self, v, xp=np):
        """Boolean array: where `v` (NumPy or JAX array, module `xp`) breaks the range."""
        out = ~xp.isfinite(v)
        if self.low is not None:
            out = out | ((v <= self.low) if self.low_open else (v < self.low))
        if self.high is not None:
            out = out | ((v >= self.high) if self.high_open else (v > self.high))
        return out

    def text(self, unit: str = "") -> str:
        """The rule in words, with `unit`: ``"> 0 m"``, ``"in [1, 1.67]"``, ``"a finite number
        (m)"``."""
        lo, hi = self.low, self.high
        u = f" {unit}" if unit and unit != "-" else ""
        if lo is None and hi is None:
            return f"a finite number{' (' + unit + ')' if u else ''}"
        if hi is None:
            return f"{'>' if self.low_open else '>='} {lo:g}{u}"
        if lo is None:
            return f"{'<' if self.high_open else '<='} {hi:g}{u}"
        return (f"in {'(' if self.low_open else '['}{lo:g}, {hi:g}"
                f"{')' if self.high_open else ']'}{u}")


FINITE = Range()
POSITIVE = Range(low=0.0, low_open=True)
NONNEGATIVE = Range(low=0.0)


def is_traced(x) -> bool:
    """Whether `x` (or any leaf of it) is a JAX tracer, whose value is unknown while tracing."""
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(x))


def concrete_call(fn, *args):
    """`fn(*args)` for a compiled `fn` and concrete `args`, concrete even inside an outer
    `jax.jit` trace (there the call would give tracers; it is then evaluated at once, under
    `jax.ensure_compile_time_eval`, which outside a trace would run it op by op, slowly)."""
    out = fn(*args)
    if is_traced(out):
        with jax.ensure_compile_time_eval():
            out = fn(*args)
    return out


def fmt(value) -> str:
    """A short text of a concrete number or array for an error message."""
    v = np.asarray(value)
    if v.ndim == 0:
        try:
            return repr(float(v))
        except (TypeError, ValueError):
            return repr(value)
    return np.array2string(v, threshold=8, precision=6)


def check_range(name: str, value, rule: Range, unit: str = "", fix: str = "") -> None:
    """Raise `ValueError` if the concrete `value` (number or array) breaks `rule`.

    The message names the field (`name`), the value (with its `unit`), the allowed range and,
    if given, the fix. A tracer is not checked (see the module docstring).
    """
    if is_traced(value):
        return
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r} is not a number; it must be "
                         f"{rule.text(unit)}.") from None
    if np.any(rule.bad(v)):
        raise ValueError(f"{message(name, v, rule, unit)}{' ' + fix if fix else ''}")


def message(name: str, value, rule: Range, unit: str = "") -> str:
    """The error text of a concrete `value` of field `name` that breaks `rule`."""
    v = np.asarray(value, dtype=float)
    what = "is not finite" if not np.all(np.isfinite(v)) else "is out of range"
    return f"{name} = {fmt(v)} {what}; it must be {rule.text(unit)}."


def number(name: str, value, rule: Range = FINITE, unit: str = "", fix: str = "") -> float:
    """`value` as a Python float after checking its type and `rule` (for settings read from the
    command line or a TOML file: a string or a list where a number belongs is refused, naming
    `name`)."""
    if isinstance(value, jax.Array) and not is_traced(value) \
            and jnp.issubdtype(value.dtype, jnp.number):
        value = np.asarray(value)  # a concrete JAX scalar is a number too
    if isinstance(value, (bool, np.bool_)) or not isinstance(
            value, (numbers.Real, np.ndarray, np.generic)) or np.ndim(value) != 0 \
            or np.asarray(value).dtype.kind not in "iuf":
        raise ValueError(f"{name} = {value!r} must be a number ({rule.text(unit)}), not a "
                         f"{type(value).__name__}.")
    check_range(name, value, rule, unit, fix)
    return float(value)


def integer(name: str, value, low: int | None = None, high: int | None = None,
            fix: str = "") -> int:
    """`value` as a Python int; a float (even 3.0), a bool or a string is refused, naming `name`,
    and so is a value outside ``[low, high]``."""
    if isinstance(value, bool) or not isinstance(value, (numbers.Integral, np.integer)):
        raise ValueError(f"{name} = {value!r} must be a whole number"
                         f"{_int_range(low, high)}, not a {type(value).__name__}"
                         f"{'. ' + fix if fix else ''}.")
    v = int(value)
    if (low is not None and v < low) or (high is not None and v > high):
        raise ValueError(f"{name} = {v} is out of range; it must be a whole number"
                         f"{_int_range(low, high)}{'. ' + fix if fix else ''}.")
    return v


def _int_range(low, high) -> str:
    if low is not None and high is not None:
        return f" from {low} to {high}"
    if low is not None:
        return f" >= {low}"
    if high is not None:
        return f" <= {high}"
    return ""


def choice(name: str, value, allowed) -> str:
    """`value` if it is one of the strings `allowed`, else `ValueError` listing them."""
    if not isinstance(value, str) or value not in allowed:
        raise ValueError(f"{name} = {value!r} is not one of {', '.join(map(repr, allowed))}.")
    return value


def is_finite(x) -> bool:
    """Whether `x` is a real, finite number (a string, a list or NaN is not)."""
    try:
        return not isinstance(x, bool) and np.ndim(x) == 0 and bool(np.isfinite(float(x)))
    except (TypeError, ValueError):
        return False


def numbers_array(name: str, value, rule: Range | None = FINITE, unit: str = "") -> np.ndarray:
    """`value` — a number or a (nested) sequence of numbers — as a float array after checking
    its type and `rule` (None: the type only); a string, or a list holding one, is refused
    naming `name`."""
    if isinstance(value, (str, bytes)) or is_traced(value):
        if is_traced(value):
            return value
        raise ValueError(f"{name} = {value!r} must be a number (or a list of numbers), not text.")
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r} must be a number (or a list of numbers).") from None
    if rule is not None:
        check_range(name, v, rule, unit)
    return v


def finite_leaves(name: str, tree) -> None:
    """Raise `ValueError` naming the first floating-point leaf of `tree` that holds a NaN or an
    infinity (its key path under `name`); tracers are skipped."""
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        if is_traced(leaf) or not hasattr(leaf, "dtype") and not isinstance(leaf, float):
            continue
        v = np.asarray(leaf)
        if v.dtype.kind in "fc" and not np.all(np.isfinite(v)):
            raise ValueError(f"{name}{jax.tree_util.keystr(path)} = {fmt(v)} is not finite; "
                             "give finite numbers.")

