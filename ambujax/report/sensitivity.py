"""Sensitivity reports: tornado figures, the plain-language summary, Markdown, a self-contained
HTML page (figures as base64 PNG, inline CSS) and JSON, all written atomically (`write_report`).
The numbers come from `ambujax.analysis.sensitivity`."""

from __future__ import annotations

import base64
import html
import io as _io
import re
from pathlib import Path

import numpy as np

from .. import design as D
from .. import io
from ..analysis.sensitivity import ROUGH, Metric, Sensitivity, aliases

FAMILIES = (("Comfort (the objective)", "objective"), ("Peak force limit", "peak_force"),
            ("Stroke limit", "stroke"))
"""The metric families of the tornado figures and the summary: (title, metric)."""


def tornado_figure(sens: Sensitivity, metric: str, top: int = 10, title: str | None = None):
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
    ax.axvline(0.0, color="k", lw=0.8)
    for yi, v in zip(y, vals):
        ax.annotate(f"{v:+.3g}", (v, yi), xytext=(3 if v >= 0 else -3, 0),
                    textcoords="offset points", va="center", ha="left" if v >= 0 else "right",
                    fontsize=7)
    lim = max([abs(v) for v in vals] + [1e-12]) * 1.3
    ax.set_xlim(-lim, lim)
    ax.set_xlabel("elasticity (p/J) ∂J/∂p (-)" if m.defined else "∂J/∂p")
    where = f", worst in {m.scenario}" if m.scenario else ""
    ax.set_title(title or f"{m.title}{where}", fontsize=10)
    from matplotlib.patches import Patch

    ax.legend(handles=[Patch(color="tab:blue", label="physical parameter"),
                       Patch(color="tab:orange", label="design variable")], fontsize=7,
              loc="best")
    ax.grid(alpha=0.3, axis="x")
    return fig


def _png(fig) -> bytes:
    import matplotlib.pyplot as plt

    buf = _io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def _fmt(x, digits=4):
    if x is None:
        return "—"
    if isinstance(x, str):
        return x
    if not np.isfinite(x):
        return "—"
    if x == 0:
        return "0"
    return f"{x:.{digits}g}"


def _table_rows(sens, metric, top, zero=False):
    """(header, rows) of a ranked table of `metric`."""
    m = sens.metrics[metric]
    entries = sens.zero_valued(metric, top) if zero else sens.ranked(metric, top)
    if zero:
        per = "per unit of p" if m.unit in ("", "-") else f"{m.unit} per unit of p"
        head = ["#", "parameter", "kind", "unit", f"∂J/∂p ({per})", "FD ∂J/∂p",
                "FD rel. error"]
        rows = [[str(r + 1), e["name"], e["kind"], e["unit"] or "—", _fmt(e["derivative"]),
                 _fmt(e["fd_derivative"]), _fmt(e["fd_rel_error"], 2)]
                for r, e in enumerate(entries)]
    else:
        head = ["#", "parameter", "kind", "value", "unit", "elasticity", "∂J/∂p",
                "FD elasticity", "FD rel. error"]
        rows = [[str(r + 1), e["name"], e["kind"], _fmt(e["value"]), e["unit"] or "—",
                 _fmt(e["elasticity"]), _fmt(e["derivative"]), _fmt(e["fd_elasticity"]),
                 _fmt(e["fd_rel_error"], 2)] for r, e in enumerate(entries)]
    return head, rows


def _curvature_rows(sens):
    head = ["parameter", "value", "unit", "elasticity E", "∂²J/∂p²",
            "κ = (p²/J) ∂²J/∂p²", "linear range |2E/κ|", "method"]
    rows = []
    for c in sens.curvature:
        method = c["method"]
        if "fd_rel_error" in c:
            method += f" (FD rel. error {c['fd_rel_error']:.1e})"
        lr = c["linear_range"]
        rows.append([c["name"], _fmt(c["value"]), c["unit"] or "—", _fmt(c["elasticity"]),
                     _fmt(c["second_derivative"]), _fmt(c["normalized"]),
                     "—" if lr is None else f"{100 * lr:.3g} %", method])
    return head, rows


def _describe_top(sens, metric, k=3, exclude=()):
    m = sens.metrics[metric]
    if not m.defined:
        return "no elasticities (the metric is exactly zero)"
    parts = []
    for e in [e for e in sens.ranked(metric) if e["name"] not in exclude][:k]:
        parts.append(f"`{e['name']}` ({e['kind']}, E = {e['elasticity']:+.3g})")
    return ", ".join(parts)


def summary_text(sens: Sensitivity) -> list[str]:
    """The report's summary, in words (Markdown paragraphs)."""
    obj = sens.metrics["objective"]
    lines = []
    top = sens.ranked("objective", 1)
    lead = top[0] if top else None
    lines.append(
        f"**Comfort.** The objective (comfort relative to the non-isolated ambulance, "
        f"{obj.value:.4f}; lower is better) is most sensitive to "
        f"{_describe_top(sens, 'objective')}."
        + (f" A 1 % larger `{lead['name']}` {'raises' if lead['elasticity'] > 0 else 'lowers'} "
           f"the objective by {abs(lead['elasticity']):.2g} % "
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
            own = f" (the limit itself, `{limit}`, has E = {e:+.3g}: it normalizes the value)"
        lines.append(f"**{fam.capitalize()} limit.** Worst in {m.scenario} at "
                     f"{100 * m.value:.1f} % of the limit (smooth maximum); besides the limit, "
                     f"most sensitive to {_describe_top(sens, metric, exclude=(limit,))}{own}.")
    z = sens.zero_valued("objective", 1)
    if z and z[0]["derivative"] != 0.0:
        lines.append(f"Of the parameters that are zero at this design (no elasticity), the "
                     f"objective changes fastest with `{z[0]['name']}` "
                     f"(∂J/∂p = {z[0]['derivative']:+.3g}"
                     + (f" per {z[0]['unit']})." if z[0]["unit"] not in ("", "-")
                        else ", per unit of the dimensionless parameter)."))
    for group in aliases(sens):
        names = [f"`{n}`" + (" (opposite sign)" if sign < 0 else "") for n, sign in group]
        air = any(n.startswith("air_spring.") for n, _ in group)
        lines.append(f"{', '.join(names[:-1])} and {names[-1]} have the same elasticity on "
                     "every metric: the model sees them only through one product of their "
                     "powers" + (" (the air-spring rate K_a = γ F_s A_c / V0, with F_s the "
                                 "static load that gravity scales)." if air else "."))
    fd_err = [m.fd_rel_error[np.isfinite(m.fd_rel_error)] for m in sens.metrics.values()
              if m.fd_rel_error is not None]
    fd_err = np.concatenate(fd_err) if fd_err else np.zeros(0)
    if fd_err.size:
        lines.append(f"Finite differences confirm the reverse-mode derivatives: median relative "
                     f"error {np.median(fd_err):.1e}, largest {np.max(fd_err):.1e} over "
                     f"{fd_err.size} checked derivatives.")
        rough = {}
        for k, m in sens.metrics.items():
            if m.fd_rel_error is None:
                continue
            for i in np.flatnonzero(np.nan_to_num(m.fd_rel_error) > ROUGH):
                if m.fd_rel_error[i] > rough.get(sens.names[i], (0.0, ""))[0]:
                    rough[sens.names[i]] = (float(m.fd_rel_error[i]), k)
        if rough:
            parts = [f"`{n}` (up to {100 * e:.2g} %, on {k})" for n, (e, k) in rough.items()]
            why = (" The wheelbase sets the rear axle's delay, so the ideal step and the "
                   "road's kinks move between samples; reverse mode differentiates the sampled "
                   "ride with them fixed." if "geometry.wheelbase" in rough else "")
            lines.append(f"Finite differences disagree by more than {100 * ROUGH:g} % for "
                         f"{', '.join(parts)}: the ride is only piecewise smooth in "
                         f"{'it' if len(rough) == 1 else 'them'}, so treat "
                         f"{'its' if len(rough) == 1 else 'their'} derivatives as "
                         f"approximate.{why}")
    return lines


_NOTES = [
    "Elasticity E = (p/J) ∂J/∂p: a 1 % larger parameter changes the metric by E %. For the "
    "constraints J = g + 1, the smooth peak as a fraction of its limit (worst scenario).",
    "Design variables are differentiated with respect to their physical value; array variables "
    "per element (axes heave, pitch, roll; `mrac.k_ff[i,j]`: columns 0–2 body velocity, 3–5 "
    "body acceleration at the AVI rectangle centre, 6 and up the front-to-rear preview lags).",
    "A changed physical parameter changes both the plant and the MRAC's design model (designed "
    "on the nominal parameters); the non-isolated reference of the objective and the Table 5 "
    "payload are held fixed.",
    "Zero-valued parameters have no elasticity; their raw derivatives are listed separately. "
    "FD: central differences, relative step h, Richardson extrapolation from h and h/2.",
]


def _value_text(m: Metric) -> str:
    if m.name == "objective":
        return (f"Objective {m.value:.5g} (comfort relative to the non-isolated ambulance, "
                "dimensionless; lower is better).")
    if m.name in D.CONSTRAINT_NAMES:
        return (f"Smooth constraint value g + 1 = {m.value:.5g} (fraction of the limit), worst "
                f"in {m.scenario}.")
    return f"Value {m.value:.5g} {m.unit}."


_LEFT = {"#", "parameter", "kind", "unit", "method", "reason", "design variable", "scale"}


def _sections(sens, top):
    """The report as (kind, payload) items shared by Markdown and HTML."""
    s = sens.settings
    items = [("h1", "Sensitivity report"), ("h2", "Summary")]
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
            items.append(("h3", f"{m.title} ({m.value:.4g} {m.unit})"))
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
    items.append(("p", f"Scenarios: {', '.join(s['scenarios'])} (weights "
                       f"{', '.join(f'{x:g}' for x in s['weights'])}); duration "
                       f"{s['duration_s']:g} s, dt {s['dt_s']:g} s; FD relative step "
                       f"{s['fd_step']:g}; top {s['top']}; curvature {s['curvature']}. "
                       f"Wall time {sens.timing.get('total', float('nan')):.1f} s (Jacobian "
                       f"{sens.timing.get('jacobian', float('nan')):.1f} s, including "
                       "compilation)."))
    items.append(("table", (["design variable", "value", "unit", "bounds", "scale"],
                            [[n, str(np.round(np.asarray(d["value"], float), 5).tolist()),
                              d["unit"] or "—",
                              f"[{np.min(d['lower']):.4g}, {np.max(d['upper']):.4g}]",
                              d["scale"]] for n, d in s["design"].items()])))
    items.append(("h2", "Method"))
    items += [("p", n) for n in _NOTES]
    return items


def _md_cell(x):
    return str(x).replace("|", "\\|")


def markdown_report(sens: Sensitivity, figures: dict, top: int = 10) -> str:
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


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1100px;
margin:2em auto;padding:0 1em;color:#222;line-height:1.45}
h1{border-bottom:2px solid #444}h2{border-bottom:1px solid #bbb;margin-top:1.8em}
table{border-collapse:collapse;margin:0.6em 0 1.2em;font-size:0.88em}
th,td{border:1px solid #ccc;padding:3px 8px}th{background:#f0f0f0}
td.num{text-align:right;font-variant-numeric:tabular-nums}
tr:nth-child(even) td{background:#fafafa}img{max-width:100%;height:auto}
code{background:#f4f4f4;padding:0 3px}
"""


def _inline_md(text: str) -> str:
    """Escape `text` for HTML, turning `code` and **bold** into tags."""
    t = html.escape(text)
    t = re.sub(r"`([^`]+)`", r"<code>\1</code>", t)
    return re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", t)


def html_report(sens: Sensitivity, pngs: dict, top: int = 10) -> str:
    """The report as one self-contained HTML page (inline CSS, figures as base64 PNG)."""
    out = ["<!DOCTYPE html>", "<html lang=\"en\"><head><meta charset=\"utf-8\">",
           "<title>ambujax sensitivity report</title>", f"<style>{_CSS}</style></head><body>"]
    for kind, payload in _sections(sens, top):
        if kind in ("h1", "h2", "h3"):
            out.append(f"<{kind}>{html.escape(payload)}</{kind}>")
        elif kind == "p":
            out.append(f"<p>{_inline_md(payload)}</p>")
        elif kind == "figure":
            if payload in pngs:
                b64 = base64.b64encode(pngs[payload]).decode("ascii")
                out.append(f"<figure><img alt=\"tornado: {html.escape(payload)}\" "
                           f"src=\"data:image/png;base64,{b64}\"></figure>")
        elif kind == "table":
            head, rows = payload
            if not rows:
                out.append("<p>(none)</p>")
                continue
            out.append("<table><thead><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in head)
                       + "</tr></thead><tbody>")
            for row in rows:
                cells = []
                for h, c in zip(head, row):
                    cls = "" if h in _LEFT else " class=\"num\""
                    cells.append(f"<td{cls}>{html.escape(str(c))}</td>")
                out.append("<tr>" + "".join(cells) + "</tr>")
            out.append("</tbody></table>")
    out.append("</body></html>")
    return "\n".join(out) + "\n"


def write_report(sens: Sensitivity, out, *, html_page: bool = True, top: int = 10,
                 prefix: str = "sensitivity") -> dict:
    """Write ``<prefix>.md``, ``<prefix>.json``, the tornado PNGs ``<prefix>_<metric>.png`` and
    (with `html_page`) ``<prefix>.html`` into `out`, atomically. Returns name -> path."""
    out = Path(out)
    written = {}
    pngs, files = {}, {}
    for _, metric in FAMILIES:
        if not sens.metrics[metric].defined:
            continue
        data = _png(tornado_figure(sens, metric, top))
        name = f"{prefix}_{metric}.png"
        written[name] = io.atomic_write_bytes(out / name, data)
        pngs[metric], files[metric] = data, name
    written[f"{prefix}.md"] = io.atomic_write_text(out / f"{prefix}.md",
                                                   markdown_report(sens, files, top))
    if html_page:
        written[f"{prefix}.html"] = io.atomic_write_text(out / f"{prefix}.html",
                                                         html_report(sens, pngs, top))
    written[f"{prefix}.json"] = io.write_json(out / f"{prefix}.json", sens.to_json())
    return written
