"""Sensitivity reports: derivatives against finite differences of the optimizer's own objective,
ranking, zero-valued parameters, the HTML/Markdown/JSON reports and the command line.

One module-level result (two scenarios, 2 s rides) is shared by the tests; the command-line test
uses the same problem structure, so it reuses the compiled Jacobian.
"""

import base64
import dataclasses
import functools
import html
import json
import re
from html.parser import HTMLParser

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from ambujax import cli
from ambujax import design as D
from ambujax import params as P
from ambujax.analysis import sensitivity as SE
from ambujax.report import fmt
from ambujax.report import sensitivity as SR
from ambujax.design import DesignSpace

SCENARIOS = (D.Scenario("watt", 20.0, "table5"), D.Scenario("iso8608:C", 60.0))
NAMES = [s.name for s in SCENARIOS]
DURATION = 2.0
CLI_SCENARIOS = ["--scenario", "watt@20/table5", "--scenario", "iso8608:C@60"]


@pytest.fixture(scope="module")
def case():
    problem, z = SE.problem_for_design(None, SCENARIOS, duration=DURATION)
    sens = SE.sensitivity(problem, z, top=3, fd_metrics=("objective", "peak_force", "stroke"),
                          scenario_names=NAMES)
    return problem, z, sens


@pytest.fixture(scope="module")
def report(case, tmp_path_factory):
    out = tmp_path_factory.mktemp("sens")
    written = SR.write_report(case[2], out, html_page=True, top=8)
    return out, written


# Compiled without LLVM optimizations: it compiles faster, and these calls are short.
@functools.partial(eqx.filter_jit, compiler_options={"xla_backend_optimization_level": 0})
def _evaluate(problem, z):
    return problem.evaluate(z)


def _metric(problem, space, z, sens, metric):
    """`metric` straight from `Problem.evaluate` (independent of the glue of
    ambujax.analysis.sensitivity)."""
    p = D.Problem(space=space, batch=problem.batch, reference=problem.reference,
                  duration=problem.duration, dt=problem.dt, remat=problem.remat,
                  objective=problem.objective)
    obj, g, aux = _evaluate(p, z)
    if metric == "objective":
        return float(obj)
    if metric.startswith("a_w["):
        return float(aux["a_w"][NAMES.index(metric[4:-1])])
    j = D.CONSTRAINT_NAMES.index(metric)
    return float(g[NAMES.index(sens.metrics[metric].scenario), j]) + 1.0


def _perturbed(problem, z, name, value):
    """(space, z) with parameter `name` (a physical path or a design-variable element) at
    `value`."""
    space = problem.space
    base_name, _, idx = name.partition("[")
    variables = {v.name: v for v in space.variables}
    if base_name in variables:
        var = variables[base_name]
        x = np.array(var.to_value(z[base_name]), float)
        if idx:
            x[tuple(int(i) for i in idx[:-1].split(","))] = value
        else:
            x = np.asarray(value, float)
        z2 = dict(z)
        z2[base_name] = var.to_unconstrained(jnp.asarray(x))
        return space, z2
    parts = name.split(".")

    def get(p):
        for part in parts:
            p = getattr(p, part)
        return p

    base = eqx.tree_at(get, space.base, jnp.asarray(value, float))
    return DesignSpace(variables=space.variables, base=base), z


def _central(problem, z, sens, name, metric, rel=1e-3):
    """Central difference with one Richardson extrapolation (relative step `rel`)."""
    i = sens.names.index(name)
    p0 = float(sens.values[i])
    h = rel * abs(p0)

    def f(p):
        space, zz = _perturbed(problem, z, name, p)
        return _metric(problem, space, zz, sens, metric)

    d1 = (f(p0 + h) - f(p0 - h)) / (2 * h)
    d2 = (f(p0 + h / 2) - f(p0 - h / 2)) / h
    return (4 * d2 - d1) / 3


def test_values_are_the_optimizers(case):
    problem, z, sens = case
    obj, g, aux = _evaluate(problem, z)
    assert sens.metrics["objective"].value == pytest.approx(float(obj), rel=1e-12)
    for j, c in enumerate(D.CONSTRAINT_NAMES):
        assert sens.metrics[c].value == pytest.approx(float(np.max(g[:, j])) + 1.0, rel=1e-12)
    for s, n in enumerate(NAMES):
        assert sens.metrics[f"a_w[{n}]"].value == pytest.approx(float(aux["a_w"][s]), rel=1e-12)
        assert sens.metrics[f"vdv[{n}]"].value == pytest.approx(float(aux["vdv"][s]), rel=1e-12)
    # No random road in the first scenario: the worst r.m.s. force is the ISO 8608 one.
    assert sens.metrics["rms_force"].scenario == NAMES[1]


@pytest.mark.parametrize("metric, names", [
    ("objective", ["body.mass", "suspension.k_front", "air_spring.volume", "mrac.lam[0]",
                   "mrac.zeta[1]"]),
    ("peak_force", ["compartment.mass", "air_spring.volume", "mrac.gamma_x"]),
    ("stroke", ["suspension.k_rear", "mrac.lam[0]"]),
    (f"a_w[{NAMES[1]}]", ["tyres.k_rear", "air_spring.damping"]),
])
def test_derivatives_match_central_differences(case, metric, names):
    problem, z, sens = case
    m = sens.metrics[metric]
    for name in names:
        i = sens.names.index(name)
        fd = _central(problem, z, sens, name, metric)
        ad = m.derivative[i]
        assert ad == pytest.approx(fd, rel=1e-4), (metric, name)
        assert m.elasticity[i] == pytest.approx(sens.values[i] / m.value * fd, rel=1e-4)


def test_builtin_finite_difference_check_agrees(case):
    _, _, sens = case
    checked = 0
    for metric in ("objective", "peak_force", "stroke"):
        for e in sens.ranked(metric, 3):
            # The wheelbase sets the rear axle's delay, which moves the road's kinks between
            # samples: its difference quotient is accurate to ~1e-3 only.
            tol = 3e-3 if e["name"] == "geometry.wheelbase" else 1e-4
            assert e["fd_rel_error"] is not None and e["fd_rel_error"] <= tol, (metric, e)
            checked += 1
    assert checked == 9
    assert all(np.isfinite(c["normalized"]) for c in sens.curvature)
    assert len(sens.curvature) == 3


def test_ranking_is_sorted_and_complete(case):
    _, _, sens = case
    assert len(set(sens.names)) == len(sens.names)
    assert sens.names.count("air_spring.volume") == 1
    assert sens.kinds[sens.names.index("air_spring.volume")] == "design"
    assert "air_spring.volume" in sens.skipped  # the physical leaf, shadowed
    assert "compartment.payload_mass" in sens.skipped
    assert not any(n.startswith("compartment.payload") for n in sens.names)
    assert {"physical", "design"} == set(sens.kinds)
    for metric, m in sens.metrics.items():
        ranked = sens.ranked(metric)
        if m.defined:
            e = [abs(r["elasticity"]) for r in ranked]
            assert e == sorted(e, reverse=True) and e[0] > 0, metric
        zero = sens.zero_valued(metric)
        d = [abs(r["derivative"]) for r in zero]
        assert d == sorted(d, reverse=True)
        assert sorted(r["name"] for r in ranked + zero) == sorted(sens.names)


def test_zero_valued_parameters_report_raw_derivative(case):
    problem, z, sens = case
    m = sens.metrics["objective"]
    zero = {r["name"]: r for r in sens.zero_valued("objective")}
    assert {"mrac.k_ff[0,0]", "geometry.avi_y", "suspension.k_antiroll_front"} <= set(zero)
    assert not any(r["name"] in zero for r in sens.ranked("objective"))
    for name in ("mrac.k_ff[0,0]", "compartment.cg_dx"):
        r = zero[name]
        assert r["elasticity"] is None and r["value"] == 0.0
        i = sens.names.index(name)
        assert np.isnan(m.elasticity[i])
        # Raw derivative against a central difference with an absolute step.
        h = 1e-3

        def f(p, name=name):
            space, zz = _perturbed(problem, z, name, p)
            return _metric(problem, space, zz, sens, "objective")

        d1 = (f(h) - f(-h)) / (2 * h)
        d2 = (f(h / 2) - f(-h / 2)) / h
        fd = (4 * d2 - d1) / 3
        assert r["derivative"] != 0.0
        assert r["derivative"] == pytest.approx(fd, rel=1e-4)
    # The built-in check covers the zero-valued parameter with the largest raw derivative.
    first = sens.zero_valued("objective", 1)[0]
    assert first["fd_rel_error"] is not None and first["fd_rel_error"] <= 1e-4, first
    assert first["fd_elasticity"] is None


def test_exactly_zero_metric_has_no_elasticity():
    e = SE._elasticity(np.array([1.0, 0.0, 2.0]), 0.0, np.array([1.0, 1.0, 1.0]))
    assert np.all(np.isnan(e))
    e = SE._elasticity(np.array([2.0, 0.0]), 4.0, np.array([1.0, 3.0]))
    assert e[0] == 0.5 and np.isnan(e[1])


class _Collector(HTMLParser):
    def __init__(self):
        super().__init__()
        self.headings, self.tables, self.images = [], [], []
        self._tag = None
        self._rows = 0
        self._in_table = False

    def handle_starttag(self, tag, attrs):
        if tag in ("h1", "h2", "h3"):
            self._tag = tag
            self.headings.append("")
        elif tag == "table":
            self._in_table, self._rows = True, 0
        elif tag == "tr" and self._in_table:
            self._rows += 1
        elif tag == "img":
            self.images.append(dict(attrs).get("src", ""))
        elif tag == "link" or (tag == "script" and "src" in dict(attrs)):
            self.images.append("EXTERNAL:" + str(dict(attrs)))  # the page loads nothing else

    def handle_endtag(self, tag):
        if tag == self._tag:
            self._tag = None
        elif tag == "table":
            self.tables.append(self._rows)
            self._in_table = False

    def handle_data(self, data):
        if self._tag:
            self.headings[-1] += data


def test_html_report_is_self_contained(report):
    out, written = report
    text = (out / "sensitivity.html").read_text()
    parser = _Collector()
    parser.feed(text)
    parser.close()
    heads = parser.headings
    assert heads[0] == "Sensitivity report"
    for h in ("Summary", "Other constraints", "Per-scenario comfort", "Curvature", "Settings",
              "Method"):
        assert h in heads, h
    assert any(h.startswith("Comfort") for h in heads)
    assert any(h.startswith("Peak force") for h in heads)
    assert any(h.startswith("Stroke") for h in heads)
    assert parser.tables and max(parser.tables) >= 9  # header + 8 ranked rows
    assert len(parser.images) == 3
    for src in parser.images:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    assert "http://" not in text and "https://" not in text


def test_markdown_and_json_reports(report, case):
    out, written = report
    sens = case[2]
    md = (out / "sensitivity.md").read_text()
    assert md.startswith("# Sensitivity report")
    for h in ("## Summary", "## Curvature", "## Settings"):
        assert h in md
    header = "| # | parameter | kind | value | unit | elasticity (-) |"
    assert md.count(header) >= 3
    top = sens.ranked("objective", 1)[0]["name"]
    assert f"| 1 | {top} |" in md
    for metric in ("objective", "peak_force", "stroke"):
        assert f"](sensitivity_{metric}.png)" in md
        assert (out / f"sensitivity_{metric}.png").read_bytes()[:4] == b"\x89PNG"
    data = json.loads((out / "sensitivity.json").read_text())
    assert set(data["metrics"]) == set(sens.metrics)
    obj = data["metrics"]["objective"]
    assert len(obj["ranked"]) + len(obj["zero_valued"]) == len(sens.names)
    assert obj["ranked"][0]["name"] == top
    assert data["settings"]["duration_s"] == DURATION
    # Every output states its settings; margins follow the project's convention.
    line = SR.settings_text(sens, 8)
    assert line.startswith(f"objective a_w ratio; rides {DURATION:g} s at dt 1 ms; scenarios "
                           f"{NAMES[0]}, {NAMES[1]}")
    assert line in md and data["settings"]["summary"] == line
    assert html.escape(line) in (out / "sensitivity.html").read_text()
    assert "g + 1" not in md
    for c in D.CONSTRAINT_NAMES:
        m = sens.metrics[c]
        assert data["metrics"][c]["margin"] == pytest.approx(1.0 - m.value, abs=1e-15)
        assert data["metrics"][c]["margin_unit"] == SE.MARGIN_UNIT
    assert "margin" not in data["metrics"]["objective"]
    peak = sens.metrics["peak_force"]
    assert (f"{fmt.MARGIN} {fmt.margin_pct(1.0 - peak.value)}" in md)


def _cells(line):
    """The cells of a Markdown table row (an escaped ``\\|`` is not a separator)."""
    return len(line.replace("\\|", "").strip().strip("|").split("|"))


def test_markdown_tables_are_well_formed(report, case):
    """Every row has its header's cells (array design variables included: the paper's MRAC
    feedforward has elements in 1/s and in -), and numbers have 4 significant figures."""
    out, _ = report
    lines = (out / "sensitivity.md").read_text().splitlines()
    tables = 0
    for i, line in enumerate(lines):
        if line.startswith("|") and (i == 0 or not lines[i - 1].startswith("|")):
            tables += 1
            n = _cells(line)
            j = i
            while j < len(lines) and lines[j].startswith("|"):
                assert _cells(lines[j]) == n, (line, lines[j])
                j += 1
    assert tables >= 10
    rows = {r[0]: r for r in SR._design_rows(case[2])}
    k_ff = [r for name, r in rows.items() if name.startswith("mrac.k_ff")]
    assert sorted(r[2] for r in k_ff) == ["-", "1/s"]
    assert all(len(r) == 5 for r in rows.values())
    assert SR._fmt(67308618.563) == "6.731e+07" and SR._fmt(960.6928) == "960.7"
    assert SR._fmt(1.234567e-7) == "1.235e-07"


def test_units_come_from_the_parameter_metadata(case):
    sens = case[2]
    assert sens.units[sens.names.index("tyres.k_rear")] == "N/m"
    for name, kind, unit in zip(sens.names, sens.kinds, sens.units):
        if kind == "physical":
            info = P.field_info(name)
            assert unit == info["unit"], name
            # A label carries no aside in parentheses that a reader could take for its unit.
            assert "(" not in info["label"], (name, info["label"])


def test_fd_agreement_noise_floor_and_real_mismatch():
    value, h = 0.15, np.array([1e-3, 1e-3, 1e-3, 20.0])
    ad = np.array([1e-13, 0.5, 0.5, 0.0])
    fd = np.array([0.0, 0.5 * (1 + 1e-5), 0.55, 1e-14])  # h = 20: floor 2.3e-14
    verdict, atol = SE.fd_agreement(ad, fd, value, h)
    assert list(verdict) == [SE.FD_BELOW_NOISE, SE.FD_AGREE, SE.FD_MISMATCH,
                             SE.FD_BELOW_NOISE]
    assert atol[0] == pytest.approx(3 * SE.FD_NOISE * value / 1e-3)
    # Not checked (NaN): no verdict.
    verdict, _ = SE.fd_agreement([1.0], [np.nan], value, [1e-3])
    assert list(verdict) == [""]


def test_fd_check_flags_a_wrong_derivative_but_not_a_zero_one(case):
    """On the report itself: no entry is a mismatch only because both derivatives are ~0, and a
    deliberately wrong reverse-mode value fed to the comparison is flagged."""
    _, _, sens = case
    m = sens.metrics["objective"]
    i = sens.names.index(sens.ranked("objective", 1)[0]["name"])
    checked = np.flatnonzero(m.fd_check != "")
    noise = m.fd_noise[checked]
    tiny = checked[np.maximum(np.abs(m.derivative[checked]), np.abs(m.fd_derivative[checked]))
                   <= noise]
    assert all(m.fd_check[k] == SE.FD_BELOW_NOISE for k in tiny)
    assert not any(m.fd_check[k] == SE.FD_MISMATCH for k in tiny)
    h = 3 * SE.FD_NOISE * abs(m.value) / m.fd_noise[i]  # the step of the check (its floor)
    wrong = m.derivative.copy()
    wrong[i] *= 1.05
    verdict, _ = SE.fd_agreement(wrong[[i]], m.fd_derivative[[i]], m.value, [h])
    assert verdict[0] == SE.FD_MISMATCH
    verdict, _ = SE.fd_agreement(m.derivative[[i]], m.fd_derivative[[i]], m.value, [h])
    assert verdict[0] == SE.FD_AGREE
    # The summary names a flagged parameter and says how many were below the noise.
    flagged = dataclasses.replace(m, fd_check=m.fd_check.copy(),
                                  fd_rel_error=m.fd_rel_error.copy())
    flagged.fd_check[i], flagged.fd_rel_error[i] = SE.FD_MISMATCH, 0.05
    text = "\n".join(SR._fd_summary(dataclasses.replace(
        sens, metrics={**sens.metrics, "objective": flagged})))
    assert f"`{sens.names[i]}` (up to 5 %, on objective)" in text


def test_one_definition_of_the_settings(monkeypatch):
    """The command line's defaults and the study's are `SETTINGS`, and a bad setting is a
    ValueError naming the field, its value and the fix."""
    parser = cli._parser()
    args = parser.parse_args(["sensitivity"])
    s = SE.SETTINGS
    assert (args.duration, args.dt, args.top, args.fd_top) == (s.duration, s.dt, s.top,
                                                               s.fd_top)
    import inspect
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parents[2] / "studies"))
    try:
        import sensitivity_report
    finally:
        sys.path.pop(0)
    assert inspect.signature(sensitivity_report.run).parameters["settings"].default is s
    for field, value, text in (("fd_top", 0, "Settings.fd_top = 0"), ("top", -1,
                               "Settings.top = -1"), ("fd_step", 0.5, "fd_step = 0.5"),
                               ("fd_metrics", ("comfort",), "unknown ['comfort']"),
                               ("curvature", "exact", "curvature = 'exact'")):
        with pytest.raises(ValueError, match=re.escape(text)):
            dataclasses.replace(s, **{field: value})


def test_cli_writes_reports_and_prints_json(capsys, tmp_path, case):
    code = cli.main(["sensitivity", "--out", str(tmp_path), "--html", "--duration",
                     str(DURATION), "--top", "2", "--json", "--no-fd", *CLI_SCENARIOS])
    out = capsys.readouterr()
    assert code == 0, out.err
    res = json.loads(out.out)
    assert len(res["metrics"]["objective"]["top"]) == 2
    assert res["metrics"]["objective"]["value"] == pytest.approx(
        case[2].metrics["objective"].value, rel=1e-12)
    for name in ("sensitivity.md", "sensitivity.html", "sensitivity.json",
                 "sensitivity_objective.png"):
        assert (tmp_path / name).is_file()


@pytest.mark.parametrize("content, suffix, message", [
    ("not = [valid", ".toml", "not valid TOML"),
    ("FULL" + '[variables."air_spring.volume"]\nvalue = 5.0\n', ".toml", "air_spring.volume"),
    ("FULL" + '[variables."body.nose"]\nvalue = 1.0\n', ".toml", "body.nose"),
    ('[variables."air_spring.volume"]\nvalue = 0.01\n', ".toml",
     "lacks the design variable(s) air_spring.damping"),
    ("{}", ".json", "holds no design variables"),
    ("x", ".txt", ".toml or .json"),
])
def test_bad_design_file_is_a_clear_error(capsys, tmp_path, content, suffix, message):
    path = tmp_path / f"design{suffix}"
    if content.startswith("FULL"):  # every other variable at its initial value
        from ambujax.design import default_variables
        from ambujax.design.files import _toml_value

        override = content[4:]
        named = override.split('"')[1]
        content = "".join(f'[variables."{v.name}"]\nvalue = {_toml_value(v.initial)}\n'
                          for v in default_variables() if v.name != named) + override
    path.write_text(content)
    code = cli.main(["sensitivity", "--design", str(path), "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2
    assert "ambujax sensitivity: error:" in err and message in err, err


def test_missing_design_file_and_bad_scenario(capsys, tmp_path):
    assert cli.main(["sensitivity", "--design", str(tmp_path / "nope.toml")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert cli.main(["sensitivity", "--scenario", "watt20"]) == 2
    assert "ROAD@KMH" in capsys.readouterr().err
    assert cli.main(["sensitivity", "--scenario", "watt@20/heavy"]) == 2
    assert "unknown load" in capsys.readouterr().err


@pytest.mark.slow
def test_exact_hessian_vector_products_match_second_differences(case):
    problem, z, _ = case
    sens = SE.sensitivity(problem, z, top=2, curvature="hvp", fd_metrics=("objective",),
                          scenario_names=NAMES)
    for c in sens.curvature:
        assert c["method"] == "hvp"
        assert c["fd_rel_error"] <= 1e-4, c
