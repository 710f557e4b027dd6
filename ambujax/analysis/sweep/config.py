"""Sweep TOML files: read, check every key, and turn into the arguments of `sweep`."""

from __future__ import annotations

from pathlib import Path


from ... import _checks as C
from ... import controllers as _controllers
from ...design import DEFAULT_CONTROLLER


from .plan import METHODS, Axis, Case
from .dataset import _outputs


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
    from ... import io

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
