"""Sensitivity reports: tornado figures, the plain-language summary, Markdown, a self-contained
HTML page (figures as base64 PNG, inline CSS) and JSON, all written atomically (`write_report`).
The numbers come from `ambujax.analysis.sensitivity`; they are written as `ambujax.report.fmt`
writes numbers (4 significant figures) and margins (``1 − value/limit`` in %, named
`ambujax.report.fmt.MARGIN`), and every output states the settings it was computed with
(`settings_text`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import design as D
from .. import io
from ..analysis.sensitivity import (FD_AGREE, FD_BELOW_NOISE, FD_MISMATCH, SETTINGS, Metric,
                                    Sensitivity, aliases)
from . import fmt
from .plots import save_figure

FAMILIES = (("Comfort (the objective)", "objective"), ("Peak force limit", "peak_force"),
            ("Stroke limit", "stroke"))
"""The metric families of the tornado figures and the summary: (title, metric)."""


def tornado_figure(sens: Sensitivity, metric: str, top: int = SETTINGS.top,
                   title: str | None = None):
    """Horizontal bars of the `top` largest elasticities of `metric`, the largest at the top;
    physical parameters in blue, design variables in orange. Returns a matplotlib figure."""
    from . import plots  # noqa: F401  (selects the Agg backend)
    import matplotlib.pyplot as plt

    m = sens.metrics[metric]
    entries = sens.ranked(metric, top)
    fig, ax = plt.subplots(figsize=(7.5, 0.38 * max(len(entries), 3) + 1.4))
    labels = [e["name"] for e in entries][::-1]
    vals = [(e["elasticity"] if m.defined else e["derivative"]) or 0.0 for e in entries][::-1]
    colors = ["tab:orange" if e["kind"] == "design" else "tab:blue" for e in entries][::-1]
    y = np.arange(len(entries))
    ax.barh(y, vals, color=colors)
    ax.set_yticks(y, labels, fontsize=8)
    ax.set_ylabel("parameter")
    ax.axvline(0.0, color="k", lw=0.8)
    for yi, v in zip(y, vals):
        ax.annotate(f"{v:+.4g}", (v, yi), xytext=(3 if v >= 0 else -3, 0),
                    textcoords="offset points", va="center", ha="left" if v >= 0 else "right",
                    fontsize=7)
    lim = max([abs(v) for v in vals] + [1e-12]) * 1.3
    ax.set_xlim(-lim, lim)
    ax.set_xlabel("elasticity (p/J) ∂J/∂p (-): % change of J per 1 % of p" if m.defined
                  else f"∂J/∂p ({_per_unit(m)})")
    where = f", worst in {m.scenario}" if m.scenario else ""
    if m.margin is not None:
        where += f", {fmt.MARGIN} {fmt.margin_pct(m.margin)}"
    ax.set_title(title or f"{m.title}{where}", fontsize=10)
    from matplotlib.patches import Patch

    ax.legend(handles=[Patch(color="tab:blue", label="physical parameter"),
                       Patch(color="tab:orange", label="design variable")], fontsize=7,
              loc="best")
    ax.grid(alpha=0.3, axis="x")
    return fig


def _fmt(x, digits=4):
    """A number as `ambujax.report.fmt.number` writes it (4 significant figures, scientific
    beyond 1e±4); text as it is; ``"—"`` for None or a non-finite value."""
    if isinstance(x, str):
        return x
    if x is not None and x == 0:
        return "0"
    return fmt.number(x, digits)


def _per_unit(m: Metric) -> str:
    return "per unit of p" if m.unit in ("", "-") else f"{m.unit} per unit of p"


def _check(e) -> str:
    return e["fd_check"] or "—"


def _table_rows(sens, metric, top, zero=False):
    """(header, rows) of a ranked table of `metric`."""
    m = sens.metrics[metric]
    entries = sens.zero_valued(metric, top) if zero else sens.ranked(metric, top)
    if zero:
        head = ["#", "parameter", "kind", "unit", f"∂J/∂p ({_per_unit(m)})", "FD ∂J/∂p",
                "FD rel. error (-)", "FD check"]
        rows = [[str(r + 1), e["name"], e["kind"], e["unit"] or "—", _fmt(e["derivative"]),
                 _fmt(e["fd_derivative"]), _fmt(e["fd_rel_error"], 2), _check(e)]
                for r, e in enumerate(entries)]
    else:
        head = ["#", "parameter", "kind", "value", "unit", "elasticity (-)",
                f"∂J/∂p ({_per_unit(m)})", "FD elasticity (-)", "FD rel. error (-)",
                "FD check"]
        rows = [[str(r + 1), e["name"], e["kind"], _fmt(e["value"]), e["unit"] or "—",
                 _fmt(e["elasticity"]), _fmt(e["derivative"]), _fmt(e["fd_elasticity"]),
                 _fmt(e["fd_rel_error"], 2), _check(e)] for r, e in enumerate(entries)]
    return head, rows


def _curvature_rows(sens):
    per = _per_unit(sens.metrics["objective"]) + "²"
    head = ["parameter", "value", "unit", "elasticity E (-)", f"∂²J/∂p² ({per})",
            "κ = (p²/J) ∂²J/∂p² (-)", "linear range |2E/κ| (%)", "method"]
    rows = []
    for c in sens.curvature:
        method = c["method"]
        if "fd_rel_error" in c:
            method += f" (FD rel. error {_fmt(c['fd_rel_error'], 2)})"
        lr = c["linear_range"]
        rows.append([c["name"], _fmt(c["value"]), c["unit"] or "—", _fmt(c["elasticity"]),
                     _fmt(c["second_derivative"]), _fmt(c["normalized"]),
                     "—" if lr is None else _fmt(100 * lr), method])
    return head, rows


def _describe_top(sens, metric, k=3, exclude=()):
    m = sens.metrics[metric]
    if not m.defined:
        return "no elasticities (the metric is exactly zero)"
    parts = []
    for e in [e for e in sens.ranked(metric) if e["name"] not in exclude][:k]:
        parts.append(f"`{e['name']}` ({e['kind']}, E = {e['elasticity']:+.4g})")
    return ", ".join(parts)


def summary_text(sens: Sensitivity) -> list[str]:
    """The report's summary, in words (Markdown paragraphs)."""
    obj = sens.metrics["objective"]
    lines = []
    top = sens.ranked("objective", 1)
    lead = top[0] if top else None
    lines.append(
        f"**Comfort.** The objective (comfort as a ratio to the non-isolated ambulance, "
        f"{_fmt(obj.value)}; lower is better) is most sensitive to "
        f"{_describe_top(sens, 'objective')}."
        + (f" A 1 % larger `{lead['name']}` {'raises' if lead['elasticity'] > 0 else 'lowers'} "
           f"the objective by {_fmt(abs(lead['elasticity']))} % "
           f"({'worse' if lead['elasticity'] > 0 else 'better'} comfort)." if lead else ""))
    for fam, metric in (("peak motor force", "peak_force"), ("stroke", "stroke"),
                        ("motor speed", "motor_speed"), ("r.m.s. motor force", "rms_force")):
        m = sens.metrics[metric]
        if not m.defined:
            lines.append(f"**{fam.capitalize()}.** Inactive in every scenario (no random road).")
            continue
        limit = D.constraint(metric).limit
        own = ""
        if limit in sens.names:
            e = m.elasticity[sens.names.index(limit)]
            own = f" (the limit itself, `{limit}`, has E = {e:+.4g}: it normalizes the value)"
        lines.append(f"**{fam.capitalize()} limit.** Worst in {m.scenario}: {fmt.MARGIN} "
                     f"{fmt.margin_pct(m.margin)} ({_inside(m)}; smooth maximum); besides the "
                     f"limit, most sensitive to "
                     f"{_describe_top(sens, metric, exclude=(limit,))}{own}.")
    z = sens.zero_valued("objective", 1)
    if z and z[0]["derivative"] != 0.0:
        lines.append(f"Of the parameters that are zero at this design (no elasticity), the "
                     f"objective changes fastest with `{z[0]['name']}` "
                     f"(∂J/∂p = {z[0]['derivative']:+.4g}"
                     + (f" per {z[0]['unit']})." if z[0]["unit"] not in ("", "-")
                        else ", per unit of the dimensionless parameter)."))
    for group in aliases(sens):
        names = [f"`{n}`" + (" (opposite sign)" if sign < 0 else "") for n, sign in group]
        air = any(n.startswith("air_spring.") for n, _ in group)
        lines.append(f"{', '.join(names[:-1])} and {names[-1]} have the same elasticity on "
                     "every metric: the model sees them only through one product of their "
                     "powers" + (" (the air-spring rate K_a = γ F_s A_c / V0, with F_s the "
                                 "static load that gravity scales)." if air else "."))
    lines += _fd_summary(sens)
    return lines


def _inside(m: Metric) -> str:
    return "inside the limit" if m.margin >= 0 else "beyond the limit"


def _fd_summary(sens: Sensitivity) -> list[str]:
    """The finite-difference check in words: how many derivatives agree, how many are below the
    noise floor, and which parameters disagree (`ambujax.analysis.sensitivity.fd_agreement`)."""
    verdicts = [(k, i, m) for k, m in sens.metrics.items() if m.fd_check is not None
                for i in np.flatnonzero(m.fd_check != "")]
    if not verdicts:
        return []
    s = sens.settings
    count = {v: sum(m.fd_check[i] == v for _, i, m in verdicts)
             for v in (FD_AGREE, FD_MISMATCH, FD_BELOW_NOISE)}
    err = np.array([m.fd_rel_error[i] for _, i, m in verdicts
                    if m.fd_check[i] != FD_BELOW_NOISE])
    lines = [f"Finite differences check {len(verdicts)} reverse-mode derivatives "
             f"(agreement: |FD − AD| ≤ {_fmt(s['fd_rtol'])} |AD| + the FD noise floor "
             f"3 · {_fmt(s['fd_noise'])} · |J| / h): {count[FD_AGREE]} agree, "
             f"{count[FD_MISMATCH]} disagree and {count[FD_BELOW_NOISE]} are "
             f"{FD_BELOW_NOISE}"
             + (f"; relative error median {_fmt(np.median(err), 2)}, largest "
                f"{_fmt(np.max(err), 2)}." if err.size else ".")]
    rough = {}
    for k, i, m in verdicts:
        if m.fd_check[i] == FD_MISMATCH and m.fd_rel_error[i] > rough.get(sens.names[i],
                                                                          (0.0, ""))[0]:
            rough[sens.names[i]] = (float(m.fd_rel_error[i]), k)
    if rough:
        parts = [f"`{n}` (up to {_fmt(100 * e, 2)} %, on {k})" for n, (e, k) in rough.items()]
        why = (" The wheelbase sets the rear axle's delay, so the ideal step and the "
               "road's kinks move between samples; reverse mode differentiates the sampled "
               "ride with them fixed." if "geometry.wheelbase" in rough else "")
        one = len(rough) == 1
        lines.append(f"Finite differences disagree beyond that tolerance for "
                     f"{', '.join(parts)}: the ride is only piecewise smooth in "
                     f"{'it' if one else 'them'}, so treat {'its' if one else 'their'} "
                     f"derivatives as approximate.{why}")
    return lines


def settings_text(sens: Sensitivity, top: int = SETTINGS.top) -> str:
    """The settings a report was computed with, in one line (every output states them)."""
    s = sens.settings
    if s.get("fd"):
        fd = (f"finite-difference check of the top {s['fd_top']} of "
              f"{', '.join(s['fd_metrics'])} (central differences, relative step "
              f"{_fmt(s['fd_step'])} with one Richardson extrapolation, tolerance "
              f"{_fmt(s['fd_rtol'])} relative plus the noise floor from a relative rounding "
              f"noise of {_fmt(s['fd_noise'])})")
    else:
        fd = "no finite-difference check"
    weights = s.get("objective_weights", {})
    objective = ("objective " + " + ".join(f"{_fmt(w)} {k}" if w != 1 else k
                                           for k, w in weights.items()) + " ratio; "
                 if weights else "")
    return (f"{objective}rides {_fmt(s['duration_s'])} s at dt {_fmt(1e3 * s['dt_s'])} ms; "
            f"scenarios "
            f"{', '.join(s['scenarios'])} (weights {', '.join(_fmt(x) for x in s['weights'])}); "
            f"{fd}; curvature {s['curvature'] or 'not computed'}; {top} rows per table.")


_NOTES = [
    "Elasticity E = (p/J) ∂J/∂p: a 1 % larger parameter changes the metric by E %. For a "
    "constraint, J = value/limit, the smooth peak as a fraction of its limit (worst scenario); "
    f"its closeness to the limit is the {fmt.MARGIN} = 1 − J, in %, positive inside the "
    "limit.",
    "Design variables are differentiated with respect to their physical value; array variables "
    "per element (axes heave, pitch, roll; `mrac.k_ff[i,j]`: columns 0–2 body velocity, 3–5 "
    "body acceleration at the AVI rectangle centre, 6 and up the front-to-rear preview lags).",
    "A changed physical parameter changes both the plant and the MRAC's design model (designed "
    "on the nominal parameters); the non-isolated reference of the objective and the Table 5 "
    "payload are held fixed.",
    "Zero-valued parameters have no elasticity; their raw derivatives are listed separately. "
    "FD: central differences, relative step h, Richardson extrapolation from h and h/2. "
    "Where both derivatives lie within the noise floor of the differences, the check says "
    f"“{FD_BELOW_NOISE}” and gives no relative error.",
]


def _value_text(m: Metric) -> str:
    if m.name == "objective":
        return (f"Objective {_fmt(m.value)} (comfort as a ratio to the non-isolated ambulance, "
                "dimensionless; lower is better).")
    if m.margin is not None:
        return (f"Worst in {m.scenario}: {fmt.MARGIN} {fmt.margin_pct(m.margin)} "
                f"({_inside(m)}; of the smooth maximum, value/limit = {_fmt(m.value)}, whose "
                "elasticities follow).")
    return f"Value {fmt.quantity(m.value, m.unit)}."


_LEFT = {"#", "parameter", "kind", "unit", "method", "reason", "design variable", "scale",
         "FD check"}


def _sections(sens, top):
    """The report as (kind, payload) items shared by Markdown and HTML."""
    items = [("h1", "Sensitivity report"), ("p", f"**Settings:** {settings_text(sens, top)}"),
             ("h2", "Summary")]
    items += [("p", line) for line in summary_text(sens)]
    for title, metric in FAMILIES:
        m = sens.metrics[metric]
        items.append(("h2", title))
        items.append(("p", _value_text(m)))
        items.append(("figure", metric))
        items.append(("table", _table_rows(sens, metric, top)))
        items.append(("h3", "Zero-valued parameters (raw derivative)"))
        items.append(("table", _table_rows(sens, metric, top, zero=True)))
    items.append(("h2", "Other constraints"))
    for metric in ("motor_speed", "rms_force"):
        m = sens.metrics[metric]
        items.append(("h3", m.title[0].upper() + m.title[1:]))
        if not m.defined:
            items.append(("p", "Inactive in every scenario (no random road): no elasticity."))
            continue
        items.append(("p", _value_text(m)))
        items.append(("table", _table_rows(sens, metric, top)))
    items.append(("h2", "Per-scenario comfort"))
    for name, m in sens.metrics.items():
        if name.startswith(("a_w[", "vdv[")):
            items.append(("h3", f"{m.title} ({fmt.quantity(m.value, m.unit)})"))
            items.append(("table", _table_rows(sens, name, top)))
    items.append(("h2", "Curvature"))
    if sens.curvature:
        items.append(("p", "Second derivative of the objective along its top parameters: "
                           "J(p(1+ε)) ≈ J (1 + E ε + κ ε²/2)."))
        items.append(("table", _curvature_rows(sens)))
    else:
        items.append(("p", "Not computed."))
    items.append(("h2", "Skipped parameters"))
    items.append(("table", (["parameter", "reason"], [[k, v] for k, v in sens.skipped.items()])))
    items.append(("h2", "Settings"))
    items.append(("p", f"{settings_text(sens, top)} Wall time "
                       f"{_fmt(sens.timing.get('total'))} s (Jacobian "
                       f"{_fmt(sens.timing.get('jacobian'))} s, including compilation)."))
    items.append(("table", (["design variable", "value", "unit", "bounds", "scale"],
                            _design_rows(sens))))
    items.append(("h2", "Method"))
    items += [("p", n) for n in _NOTES]
    return items


def _design_rows(sens: Sensitivity) -> list:
    """The design-variable table: a scalar variable on one row; an array variable on one row
    per unit of its elements (e.g. the MRAC feedforward's 1/s and - columns), with the range of
    their values and bounds, so that every row has the table's five cells."""
    units = dict(zip(sens.names, sens.units))
    rows = []
    for name, d in sens.settings["design"].items():
        value = np.asarray(d["value"], float)
        lower = np.broadcast_to(np.asarray(d["lower"], float), value.shape).ravel()
        upper = np.broadcast_to(np.asarray(d["upper"], float), value.shape).ravel()
        if value.ndim == 0:
            rows.append([name, _fmt(float(value)), units.get(name, d["unit"]) or "—",
                         f"[{_fmt(lower[0])}, {_fmt(upper[0])}]", d["scale"]])
            continue
        el = [units.get(n, d["unit"]) for n in _index_names(name, value.shape)]
        shape = "×".join(str(n) for n in value.shape)
        for u in dict.fromkeys(el):
            sel = np.array([x == u for x in el])
            v, lo, hi = value.ravel()[sel], lower[sel], upper[sel]
            same = np.all(lo == lo[0]) and np.all(hi == hi[0])
            rows.append([f"{name} ({shape}): {sel.sum()} elements in {u}",
                         f"{_fmt(v.min())} to {_fmt(v.max())}", u or "—",
                         f"[{_fmt(lo.min())}, {_fmt(hi.max())}]"
                         + ("" if same else " (per element)"), d["scale"]])
    return rows


def _index_names(name, shape):
    return [f"{name}[{','.join(str(i) for i in idx)}]" for idx in np.ndindex(*shape)]


def _md_cell(x):
    return str(x).replace("|", "\\|")


def markdown_report(sens: Sensitivity, figures: dict, top: int = SETTINGS.top) -> str:
    """The report as Markdown; `figures` maps a metric to its PNG file name (relative)."""
    out = []
    for kind, payload in _sections(sens, top):
        if kind == "h1":
            out += [f"# {payload}", ""]
        elif kind == "h2":
            out += [f"## {payload}", ""]
        elif kind == "h3":
            out += [f"### {payload}", ""]
        elif kind == "p":
            out += [payload, ""]
        elif kind == "figure":
            if payload in figures:
                out += [f"![tornado: {payload}]({figures[payload]})", ""]
        elif kind == "table":
            head, rows = payload
            if not rows:
                out += ["(none)", ""]
                continue
            out.append("| " + " | ".join(_md_cell(h) for h in head) + " |")
            out.append("|" + "|".join("---" if h in _LEFT else "---:" for h in head) + "|")
            out += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in rows]
            out.append("")
    return "\n".join(out)


def html_report(sens: Sensitivity, files: dict, base, top: int = SETTINGS.top) -> str:
    """The report as one self-contained HTML page: `markdown_report` rendered by
    `ambujax.report.html.page`, the tornado figures (`files`: metric -> PNG name in the
    folder `base`) embedded."""
    from . import html as _html

    return _html.page(markdown_report(sens, files, top), title="ambujax sensitivity report",
                      base=base)


def write_report(sens: Sensitivity, out, *, html_page: bool = True, top: int = SETTINGS.top,
                 prefix: str = "sensitivity") -> dict:
    """Write ``<prefix>.md``, ``<prefix>.json``, the tornado PNGs ``<prefix>_<metric>.png`` and
    (with `html_page`) ``<prefix>.html`` into `out`, atomically. Returns name -> path."""
    out = Path(out)
    written = {}
    files = {}
    for _, metric in FAMILIES:
        if not sens.metrics[metric].defined:
            continue
        name = f"{prefix}_{metric}.png"
        written[name] = save_figure(tornado_figure(sens, metric, top), out / name)
        files[metric] = name
    written[f"{prefix}.md"] = io.atomic_write_text(out / f"{prefix}.md",
                                                   markdown_report(sens, files, top))
    if html_page:
        written[f"{prefix}.html"] = io.atomic_write_text(out / f"{prefix}.html",
                                                         html_report(sens, files, out, top))
    data = sens.to_json()
    data["settings"] = {**data["settings"], "table_rows": top,
                        "summary": settings_text(sens, top)}
    written[f"{prefix}.json"] = io.write_json(out / f"{prefix}.json", data)
    return written
