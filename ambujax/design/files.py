"""Design files: the TOML and JSON files that hold one design.

``ambujax optimize`` writes ``design.toml`` (a top-level ``controller``, the registry name, and one
``[variables."NAME"]`` table per design variable with its ``value``, ``unit``, ``lower``,
``upper`` and ``scale``) and ``design.json`` (the same under ``"controller"`` and ``"design"``,
with the run's summary). `read_design` reads either back; `design_toml` writes the TOML form.
The names are those of `ambujax.design.resolve`: a path into `ambujax.Params` or a registered
controller's ``NAME.FIELD``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .. import controllers as _controllers
from .. import io as _io
from .space import DEFAULT_CONTROLLER, default_variables, resolve


DESIGN_KEYS = ("controller", "variables")
"""The top-level keys of a ``design.toml``."""
VARIABLE_FIELDS = ("value", "unit", "lower", "upper", "scale")
"""The fields of one design variable, in the order ``design.toml`` writes them (``value`` is
required when reading; the others record the variable's bounds and scale)."""


def _toml_value(v):
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(float(v))


def design_toml(described: dict, header: str = "", controller: str | None = None) -> str:
    """A design (from `DesignSpace.describe`) as TOML: its controller (registry name) and one
    table per variable."""
    lines = [f"# {line}" for line in header.splitlines()] + [""]
    if controller is not None:
        lines += [f"controller = {_toml_value(controller)}", ""]
    for name, d in described.items():
        lines.append(f'[variables."{name}"]')
        for key in VARIABLE_FIELDS:
            lines.append(f"{key} = {_toml_value(d[key])}")
        lines.append("")
    return "\n".join(lines)



def read_design(path) -> tuple[str, dict]:
    """The controller (registry name) and the physical design values (name -> numpy array) of a
    design file written by ``ambujax optimize``: ``design.toml`` (a top-level ``controller`` and
    one ``[variables."name"]`` table with a ``value`` per variable) or ``design.json`` (its
    ``"controller"`` and ``"design"`` entries). A file without ``controller`` is an MRAC design
    (the files written before controllers could be chosen). Use `DesignSpace.from_values` to turn
    the values into the optimizer's vector.

    The file is read strictly: a syntax error, an unknown top-level key of a ``design.toml``
    (`DESIGN_KEYS`), an unknown field of a variable (`VARIABLE_FIELDS`), ``lower > upper`` or a
    value outside the variable's recorded bounds raises `ValueError` naming the file and the
    key: a typo never goes unnoticed."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"design file {path} does not exist.")
    if path.suffix == ".toml":
        _, doc = _io.read_toml(path, "design file")
        _io.check_keys(f"design file {path}", "the file", doc, DESIGN_KEYS)
        data = doc.get("variables", {})
    elif path.suffix == ".json":
        try:
            doc = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"design file {path} is not valid JSON (truncated?): {e}") from None
        if not isinstance(doc, dict):
            raise ValueError(f"design file {path}: a design.json holds one object (with "
                             f"'controller' and 'design'), not a {type(doc).__name__}.")
        data = doc.get("design", doc)
    else:
        raise ValueError(f"design file {path}: use a .toml or .json file written by "
                         "'ambujax optimize'.")
    if not isinstance(data, dict):
        raise ValueError(f"design file {path}: the design variables must be a table of "
                         f"variables (name -> {{value, ...}}), not {data!r}.")
    controller = doc.get("controller", DEFAULT_CONTROLLER)
    try:
        _controllers.get(controller)
    except ValueError as e:
        raise ValueError(f"design file {path}: {e}") from None
    out = {}
    for name, d in data.items():
        if name == "controller":
            continue
        if not isinstance(d, dict) or "value" not in d:
            raise ValueError(f"design file {path}: variable {name!r} has no 'value'.")
        _io.check_keys(f"design file {path}", f"variable {name!r}", d, VARIABLE_FIELDS)
        out[name] = _numbers(path, name, "value", d["value"])
        bounds = {k: _numbers(path, name, k, d[k]) for k in ("lower", "upper") if k in d}
        _check_bounds(path, name, out[name], bounds)
    if not out:
        raise ValueError(f"design file {path} holds no design variables.")
    for name in out:
        try:
            resolve(name, controller)
        except ValueError as e:
            raise ValueError(f"design file {path}: {e}") from None
    # A design file describes a whole design: a default variable it lacks would silently take
    # the paper's value, so it is refused.
    missing = sorted({v.name for v in default_variables(None, controller)} - set(out))
    if missing:
        raise ValueError(f"design file {path} lacks the design variable(s) {', '.join(missing)}; "
                         "a design file written by 'ambujax optimize' lists every variable. Add "
                         "them (with their values) rather than let them default silently.")
    return controller, out


def _numbers(path, name: str, key: str, value) -> np.ndarray:
    """`value` (a number or a nested list of numbers) as a finite float array."""
    try:
        x = np.asarray(value, float)
    except (TypeError, ValueError):
        raise ValueError(f"design file {path}: variable {name!r} has {key} {value!r}; it must "
                         "be a number or a list of numbers.") from None
    if not np.all(np.isfinite(x)):
        raise ValueError(f"design file {path}: variable {name!r} {key} = {x.tolist()} is not "
                         "finite.")
    return x


def _check_bounds(path, name: str, value: np.ndarray, bounds: dict) -> None:
    """Refuse ``lower > upper`` and a value outside the recorded bounds (shapes must match)."""
    for key, b in bounds.items():
        if b.shape not in ((), value.shape):
            raise ValueError(f"design file {path}: variable {name!r} {key} has shape {b.shape}, "
                             f"its value {value.shape}.")
    if "lower" in bounds and "upper" in bounds and np.any(bounds["lower"] > bounds["upper"]):
        raise ValueError(f"design file {path}: variable {name!r} has lower = "
                         f"{bounds['lower'].tolist()} > upper = {bounds['upper'].tolist()}; "
                         "swap them or fix the typo.")
    if ("lower" in bounds and np.any(value < bounds["lower"])) or \
            ("upper" in bounds and np.any(value > bounds["upper"])):
        raise ValueError(f"design file {path}: variable {name!r} value {value.tolist()} lies "
                         f"outside its bounds [{np.asarray(bounds.get('lower', -np.inf)).tolist()}, "
                         f"{np.asarray(bounds.get('upper', np.inf)).tolist()}].")


def start_values(path, space) -> tuple[dict, list]:
    """The physical values a design file (`read_design`) gives the variables of `space`, to start
    an optimization from: a physical parameter by its path, a controller tunable by its field
    (so that an output-feedback design's ``sof.gain`` starts ``sof_mrac.gain``). Variables of
    `space` the file does not give keep their initial values (`DesignSpace.from_values`).

    **Returns:** ``(values, ignored)``: name -> value for `space`, and the file's variables that
    `space` has no place for (another controller's tunables, another shape).
    """
    controller, values = read_design(path)
    known = {v.name: v for v in space.variables}
    out, ignored = {}, []
    for name, x in values.items():
        kind, target = resolve(name, controller)
        new = name if kind == "param" else f"{space.controller_name}.{target}"
        v = known.get(new)
        if v is None or np.shape(x) != v.shape:
            ignored.append(name)
        else:
            out[new] = x
    return out, ignored


def design_point(path, space):
    """The point of `space` (its unconstrained coordinates) that a design file gives: the
    file's values for the space's variables (`start_values`), the others at their initial
    values."""
    values, _ = start_values(path, space)
    return space.from_values(values)
