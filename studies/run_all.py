"""The main job: run the studies on the built-in default scenarios and write one report.

``python studies/run_all.py [--out results]`` (what ``make demo`` runs). Each study writes its
own files under OUT; this script then writes ``OUT/report.html`` — one self-contained page (every
figure embedded; it opens offline) with a summary first: the optimized design against the
non-isolated ambulance and the paper's design, every limit with its margin, in words and
numbers — followed by each study with its figures, and ``OUT/report.md``, the same report as
Markdown (the figures linked). The terminal gets the summary and a status line per phase.
"""

from __future__ import annotations

import argparse
import datetime
import re
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import design_map  # noqa: E402
import optimize_design  # noqa: E402
import paper_reproduction  # noqa: E402
import passive_baseline  # noqa: E402
import sensitivity_report  # noqa: E402

from ambujax import io  # noqa: E402
from ambujax import use_float64  # noqa: E402
from ambujax.report import compare as CMP  # noqa: E402
from ambujax.report import fmt  # noqa: E402
from ambujax.report import html  # noqa: E402

use_float64()  # ambujax's figures are float64 (import ambujax changes no JAX setting)

STUDIES = (
    # (key, title, module, its Markdown relative to OUT)
    ("passive", "Passive baseline", passive_baseline, "passive_baseline.md"),
    ("reproduction", "Paper reproduction", paper_reproduction, "paper_reproduction.md"),
    ("optimize", "Design optimization", optimize_design, "optimize/optimized_design.md"),
    ("map", "The optimized design's neighbourhood", design_map, "design_map.md"),
    ("sensitivity", "Sensitivity of the optimized design", sensitivity_report,
     "sensitivity.md"),
)
SHORT_RUN = {"overwrite": True}
"""The main job runs the design optimization of ``studies/design.toml`` as ``ambujax optimize
--config studies/design.toml`` does, to its convergence test. It starts afresh each time: an
earlier run in ``OUT/optimize`` is moved into ``OUT/optimize/previous-<UTC time>/`` (never
deleted), so ``make demo`` can be run again."""
WORDS = {"a_w": "a_w (the Wk-weighted r.m.s. acceleration at the pelvis)",
         "vdv": "VDV", "a_w_head": "a_w at the head"}
"""The objective's metrics in words."""
_LINK = re.compile(r"(!\[[^\]]*\]\()([^)\s]+)(\))")


def _rebased(markdown: str, folder: str) -> str:
    """A study's Markdown with its figure links relative to OUT (the study wrote them relative
    to its own file's `folder`) and its headings one level down."""
    if folder:
        markdown = _LINK.sub(lambda m: f"{m.group(1)}{folder}/{m.group(2)}{m.group(3)}",
                             markdown)
    return re.sub(r"^(#+) ", r"#\1 ", markdown, flags=re.M)


def summary_section(opt: dict) -> list[str]:
    """The report's first section, from the design optimization's summary
    (`ambujax.report.optimize.write_results`): the optimized design against the non-isolated
    ambulance and the paper's design, ride by ride, and every limit with its margin."""
    paper, best = optimize_design.PAPER, "optimized"
    comp = opt["compared"]
    names = opt["scenario_names"]
    required = float(opt["margin_required"])
    lines = ["## Summary", "",
             f"The design problem (`studies/design.toml`): the air spring's volume and damping and "
             f"the controller `{opt['controller']}` tuned together over {len(names)} rides "
             f"({', '.join(names)}), every limit of the AVI motors kept "
             f"{100 * required:g} % inside its rating. The objective is the patient's "
             f"{' + '.join(WORDS.get(k, k) for k in opt['objective_weights'])} as a ratio to "
             "the non-isolated ambulance's on the same ride, averaged over the rides (lower is "
             "better): "
             f"**{comp[best]['objective']:.4g}** for the optimized design, "
             f"{comp[paper]['objective']:.4g} for the paper's design.", "",
             f"- {CMP.limits_words('The optimized design', comp[best]['limits'], required)}",
             f"- {CMP.limits_words('The ' + paper, comp[paper]['limits'], required)}"]
    lower = CMP.lower_but_broken("The " + paper, comp[paper]["limits"],
                                 comp[paper]["objective"], comp[best]["objective"])
    if lower:
        lines.append(f"- {lower}")
    if "optimized, Γ = 0" in comp:
        g0 = comp["optimized, Γ = 0"]
        lines.append(f"- With its adaptation off (Γ = 0) the optimized design's objective is "
                     f"{g0['objective']:.4g} "
                     f"({100 * (g0['objective'] / comp[best]['objective'] - 1):+.1f} %).")
    rob = opt.get("robustness")
    if rob:
        lines.append(f"- Robustness check (sensor noise and bias, compartment mass ±20 %, the "
                     f"hump at other speeds): "
                     + ("every limit held in every case" if rob["all_limits_held"] else
                        "some limits broken")
                     + f"; smallest {fmt.MARGIN} {fmt.margin_pct(rob['worst_margin'])} "
                       f"({rob['worst_case']}).")
    lines += ["", "| ride | non-isolated a_w (m/s²) | paper's design a_w | a_w cut | "
              "optimized a_w | a_w cut |", "|---|---:|---:|---:|---:|---:|"]
    for i, name in enumerate(names):
        lines.append(f"| {name} | {fmt.number(opt['non_isolated_a_w'][i])} | "
                     f"{fmt.number(comp[paper]['a_w'][i])} | "
                     f"{comp[paper]['reduction_a_w_pct'][i]:.1f} % | "
                     f"{fmt.number(comp[best]['a_w'][i])} | "
                     f"{comp[best]['reduction_a_w_pct'][i]:.1f} % |")
    lines += ["", "Every limit, on the ride that comes closest to it "
              f"({fmt.MARGIN}, negative beyond the limit):", "",
              CMP.limits_table({paper: comp[paper]["limits"], best: comp[best]["limits"]},
                               required), "",
              "![The rides of the non-isolated ambulance, the paper's design and the optimized "
              "one (nominal load): Wk-weighted acceleration at the pelvis, the largest AVI "
              "stroke and motor force command, limits dashed](optimize/time_histories.png)",
              ""]
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results"))
    args = ap.parse_args(argv)
    out = args.out
    t0 = time.perf_counter()
    results, sections, timings = {}, [], []
    for k, (key, title, study, md) in enumerate(STUDIES, 1):
        ts = time.perf_counter()
        print(f"== [{k}/{len(STUDIES)}] {title}", flush=True)
        if key == "optimize":
            results[key] = study.run(out, **SHORT_RUN)
        elif key in ("map", "sensitivity"):
            results[key] = study.run(out, design=out / "optimize" / "design.toml")
        else:
            results[key] = study.run(out)
        timings.append((title, time.perf_counter() - ts))
        print(f"   {title}: {timings[-1][1]:.1f} s", flush=True)
        folder = str(Path(md).parent) if Path(md).parent != Path(".") else ""
        sections += [_rebased((out / md).read_text(), folder), ""]
    total = time.perf_counter() - t0
    today = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    summary = summary_section(results["optimize"])
    contents = ["## Contents", ""] + [f"{k}. {title}" for k, (_, title, _, _)
                                      in enumerate(STUDIES, 1)] + [""]
    tail = ["## Run", "", f"Written by `studies/run_all.py` on {today}; wall time "
            f"{total:.0f} s in all (compilation included):", "",
            "| study | wall time (s) |", "|---|---:|",
            *[f"| {title} | {t:.1f} |" for title, t in timings], ""]
    text = "\n".join(["# ambujax report: active vibration isolation of the patient "
                      "compartment", "",
                      "The studies on the built-in default scenarios: the non-isolated and the "
                      "passively isolated ambulance, the source paper's controllers, the design "
                      "optimization, its design's neighbourhood and its sensitivity. SI "
                      "units; strokes in mm.",
                      "", *summary, *contents, *sections, *tail])
    report_md = io.atomic_write_text(out / "report.md", text)
    report = html.write_page(out / "report.html", text, title="ambujax report", base=out)
    print()
    words = summary[:next(i for i, line in enumerate(summary) if line.startswith("|"))]
    print("\n".join(line.replace("**", "") for line in words).rstrip())
    print(f"\nreport: {report} (self-contained HTML; Markdown: {report_md}); "
          f"wall time {total:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
