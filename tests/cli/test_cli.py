"""The command line: outputs, files written, and rejected input."""

import csv
import json

import numpy as np
import pytest

from ambujax import cli
from ambujax.cli import EXIT_FAILED_RIDE


def _run(capsys, *argv):
    code = cli.main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_simulate_json_keys_and_values(capsys):
    code, out, _ = _run(capsys, "simulate", "--model", "isolated", "--controller", "skyhook",
                        "--road", "watt", "--speed-kmh", "20", "--duration", "3", "--json")
    assert code == 0
    res = json.loads(out)
    for k in ("a_w", "vdv", "mtvv", "peak_acc", "max_stroke", "max_force", "comfort_class"):
        assert k in res
    assert 0 < res["a_w"] <= res["peak_acc"]
    assert 0 < res["max_force"] < 1488.0
    assert res["comfort_class"] in ("not uncomfortable", "a little uncomfortable",
                                    "fairly uncomfortable", "uncomfortable",
                                    "very uncomfortable", "extremely uncomfortable")


def test_simulate_reports_every_limit_and_flags_the_broken_one(capsys):
    """Skyhook on the Watt hump breaks the 75 mm stroke: the JSON gives each limit's value,
    rating (SI, unit named) and margin 1 − value / limit in %, ``limits_ok`` false; the text
    shows the stroke in mm and marks it. The r.m.s. force applies on random roads only (as
    in the design problem), so it does not fail the hump ride."""
    ride = ("simulate", "--controller", "skyhook", "--road", "watt", "--duration", "4")
    code, out, _ = _run(capsys, *ride, "--json")
    assert code == 0
    res = json.loads(out)
    stroke = res["limits"]["stroke"]
    assert stroke["unit"] == "m" and stroke["limit"] == 0.075
    assert stroke["value"] == res["max_stroke"] > 0.075
    assert stroke["margin_pct"] == pytest.approx(100 * (1 - res["max_stroke"] / 0.075))
    assert res["limits_ok"] is False and res["units"]["max_stroke"] == "m"
    assert res["limits"]["rms_force"]["applies"] is False
    assert res["limits"]["peak_force"]["margin_pct"] > 0
    code, text, _ = _run(capsys, *ride)
    line = next(x for x in text.splitlines() if "AVI stroke" in x)
    assert "OVER THE LIMIT" in line and f"{1e3 * res['max_stroke']:.4g} mm" in line
    assert "limits held: NO (AVI stroke)" in text
    assert "OVER THE LIMIT" not in next(x for x in text.splitlines() if "r.m.s." in x)
    # Passive on the step holds every limit.
    code, out, _ = _run(capsys, "simulate", "--road", "step", "--duration", "3", "--json")
    res = json.loads(out)
    assert res["limits_ok"] is True
    assert all(v["margin_pct"] >= 0 for v in res["limits"].values())


def test_simulate_nonisolated_has_no_stroke_and_load_changes_result(capsys):
    _, out, _ = _run(capsys, "simulate", "--model", "nonisolated", "--road", "step",
                     "--duration", "3", "--json")
    nominal = json.loads(out)
    assert nominal["model"] == "nonisolated"
    assert nominal["max_stroke"] == 0.0 and nominal["max_force"] == 0.0
    _, out, _ = _run(capsys, "simulate", "--model", "nonisolated", "--road", "step",
                     "--duration", "3", "--json", "--load", "table5")
    assert json.loads(out)["a_w"] != nominal["a_w"]
    # No AVI units, no motor limits: none reported as held.
    assert nominal["limits"] == {} and nominal["limits_ok"] is None
    _, text, _ = _run(capsys, "simulate", "--model", "nonisolated", "--road", "step",
                      "--duration", "3")
    assert "limits: none (the non-isolated ambulance has no AVI units)" in text
    assert "limits held" not in text


def test_simulate_a_ride_that_meets_nothing_says_so(capsys, tmp_path):
    """A profile that stays flat (relative to its first point) moves nothing: the ride fails
    with its reason and no number reads as a result; the JSON's status, metrics and limits
    agree."""
    flat = tmp_path / "flat.csv"
    flat.write_text("x,z_left,z_right\n0,0.02,0.03\n50,0.02,0.03\n")
    code, out, err = _run(capsys, "simulate", "--road", str(flat), "--duration", "2", "--json")
    assert code == EXIT_FAILED_RIDE
    res = json.loads(out)
    assert res["status"] == "unexcited" and "nothing to measure" in res["reason"]
    assert res["a_w"] is None and res["comfort_class"] is None and res["limits_ok"] is False
    assert all(v["margin_pct"] is None for v in res["limits"].values())
    code, _, err = _run(capsys, "simulate", "--road", str(flat), "--duration", "2")
    assert code == EXIT_FAILED_RIDE
    assert "the ride failed (unexcited): nothing to measure" in err


def test_simulate_out_writes_csv_and_png(capsys, tmp_path):
    code, out, _ = _run(capsys, "simulate", "--road", "step", "--duration", "2",
                        "--out", str(tmp_path))
    assert code == 0 and "a_w" in out and "comfort" in out
    with open(tmp_path / "trajectory.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2000
    assert {"t_s", "pelvis_acc_m_s2", "stroke_fl_m", "force_rr_N"} <= set(rows[0])
    png = (tmp_path / "trajectory.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((tmp_path / "metrics.json").read_text())["a_w"] > 0


def test_modes_json(capsys):
    code, out, _ = _run(capsys, "modes", "--model", "nonisolated", "--json")
    assert code == 0
    modes = json.loads(out)
    assert len(modes) >= 7
    for m in modes:
        assert {"frequency_hz", "damping_ratio", "dominant_dof"} <= set(m)
    iso = json.loads(_run(capsys, "modes", "--model", "isolated", "--load", "table5",
                          "--json")[1])
    assert any(m["dominant_dof"] == "z_c" for m in iso)


def test_modes_out_writes_json_and_transmissibility_png(capsys, tmp_path):
    code, _, _ = _run(capsys, "modes", "--out", str(tmp_path))
    assert code == 0
    assert len(json.loads((tmp_path / "modes_isolated.json").read_text())) >= 10
    png = (tmp_path / "transmissibility_isolated.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_simulate_set_shortcut_and_design_file_agree_with_the_api(capsys, tmp_path):
    """``--set skyhook.gain=5000``, ``--skyhook-gain 5000`` and a design file of the skyhook
    give the ride of ``ambujax.Skyhook(5000)`` on the same vehicle; a tunable of another
    controller is refused before any compute."""
    import ambujax as aj

    ride = ("simulate", "--road", "step", "--duration", "1.5", "--json")
    by_set = json.loads(_run(capsys, *ride, "--controller", "skyhook",
                             "--set", "skyhook.gain=5000", "--set",
                             "air_spring.volume=0.01")[1])
    by_option = json.loads(_run(capsys, *ride, "--controller", "skyhook", "--skyhook-gain",
                                "5000", "--set", "air_spring.volume=0.01")[1])
    (tmp_path / "design.toml").write_text(
        'controller = "skyhook"\n[variables."air_spring.volume"]\nvalue = 0.01\n'
        '[variables."air_spring.damping"]\nvalue = 10.0\n[variables."skyhook.gain"]\n'
        'value = 5000.0\n')
    by_file = json.loads(_run(capsys, *ride, "--design", str(tmp_path / "design.toml"))[1])
    p = aj.design.design_space(controller="skyhook").params_of(
        {"air_spring.volume": 0.01, "air_spring.damping": 10.0})
    api = aj.ride_metrics(aj.simulate(p, aj.road.parse_road("step"), aj.Skyhook(5000.0),
                                      speed=20 / 3.6, duration=1.5))
    for res in (by_set, by_option, by_file):
        assert res["controller"] == "skyhook"
        assert res["a_w"] == pytest.approx(float(api["a_w"]), rel=1e-12)
    code, _, err = _run(capsys, *ride, "--controller", "pole", "--set", "skyhook.gain=5000")
    assert code == cli.EXIT_BAD_INPUT
    assert "'skyhook.gain' is a tunable of the controller 'skyhook'" in err
    # Another controller with the design file rides its vehicle only, and says so.
    code, text, err = _run(capsys, *ride, "--design", str(tmp_path / "design.toml"),
                           "--controller", "passive")
    passive = aj.ride_metrics(aj.simulate(p, aj.road.parse_road("step"), aj.Passive(),
                                          speed=20 / 3.6, duration=1.5))
    assert code == 0 and json.loads(text)["a_w"] == pytest.approx(float(passive["a_w"]),
                                                                  rel=1e-12)
    assert "is a design of the controller 'skyhook'" in err and "'passive'" in err


@pytest.mark.parametrize("argv,match", [
    (["simulate", "--bogus"], "unrecognized arguments: --bogus"),
    (["simulate", "--model", "half"], "invalid choice: 'half'"),
    (["modes", "--model", "rigid"], "invalid choice: 'rigid'"),
    (["simulate", "--controller", "mpc"], "invalid choice: 'mpc'"),
    (["simulate", "--speed-kmh", "-3"], "must be a finite positive number"),
    (["simulate", "--speed-kmh", "inf"], "must be a finite positive number"),
    (["simulate", "--speed-kmh", "fast"], "is not a number"),
    (["modes", "--controller", "skyhook"], "unrecognized arguments: --controller"),
    (["launch"], "invalid choice: 'launch'"),
])
def test_bad_cli_options_are_rejected(capsys, argv, match):
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    assert e.value.code == 2
    assert match in capsys.readouterr().err


def test_bad_road_and_incompatible_controller(capsys):
    code, _, err = _run(capsys, "simulate", "--road", "cobblestones", "--duration", "1")
    assert code == 2 and "cobblestones" in err
    code, _, err = _run(capsys, "simulate", "--model", "nonisolated", "--controller", "skyhook")
    assert code == 2 and "--controller skyhook needs the AVI motors; use --model isolated" in err


# pole and lqr slow-marked: the command's path is the same, and both controllers ride by default
# in controllers/test_registry.py and test_state_feedback.py.
@pytest.mark.parametrize("controller", [pytest.param("pole", marks=pytest.mark.slow),
                                        pytest.param("lqr", marks=pytest.mark.slow), "mrac"])
def test_simulate_model_based_controllers(capsys, controller):
    code, out, _ = _run(capsys, "simulate", "--controller", controller, "--road", "step",
                        "--duration", "2", "--load", "table5", "--json")
    res = json.loads(out)
    assert code == 0 and res["status"] == "ok" and res["controller"] == controller
    assert 0 < res["max_force"] < 1488.0 and res["max_stroke"] > 0


@pytest.mark.slow  # the load change itself is tested in test_mrac and test_simulate
def test_simulate_join_at_adds_the_specialist(capsys):
    args = ["simulate", "--controller", "mrac", "--road", "step", "--duration", "4", "--json"]
    base = json.loads(_run(capsys, *args)[1])
    joined = json.loads(_run(capsys, *args, "--join-at", "3")[1])
    assert joined["rms_force"] > 1.2 * base["rms_force"]  # the motors take up the new weight
    code, _, err = _run(capsys, *args, "--join-at", "9")
    assert code == 2 and "must lie inside the ride" in err


@pytest.mark.slow  # the whole reproduction study (make demo runs it too)
def test_reproduce_json(capsys, tmp_path):
    code, out, err = _run(capsys, "reproduce", "--json", "--duration", "1.5", "--out",
                          str(tmp_path))
    assert code == 0
    # A status line per controller and road, and per load-change ride, as the study runs.
    assert "ambujax reproduce:   1/7 non-isolated, both roads and loads (" in err
    assert "ambujax reproduce:   7/7 load change, MRAC, Γ = 0 (" in err
    res = json.loads(out)
    assert set(res["scenarios"]) == {"step/nominal", "step/table5", "watt/nominal",
                                     "watt/table5"}
    for scenario in res["scenarios"].values():
        assert {"non-isolated", "pole placement", "LQR"} <= set(scenario)
        for m in scenario.values():
            for k in ("a_w", "vdv", "mtvv", "peak_acc", "max_stroke", "max_force",
                      "comfort_class", "reduction_a_w_pct", "limits_ok"):
                assert k in m
        assert scenario["non-isolated"]["reduction_a_w_pct"] == 0.0
    md = (tmp_path / "paper_reproduction.md").read_text()
    assert "Beside the paper's claims" in md and "| watt |" in md
    assert (tmp_path / "mrac_tracking_watt.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.slow  # a real problem; the folder and resume rules run fast in test_run_folders
def test_optimize_json_and_resume(capsys, tmp_path):
    cfg = tmp_path / "d.toml"
    cfg.write_text('[optimize]\nmax_iter = 3\nduration = 1.5\ncheckpoint_every = 1\n'
                   '[[scenario]]\nroad = "step"\nspeed_kmh = 20\n')
    out = tmp_path / "opt"
    code, text, err = _run(capsys, "optimize", "--config", str(cfg), "--out", str(out), "--json")
    assert code == 0
    res = json.loads(text)
    assert "air_spring.volume" in res["design"] and res["iterations"] == 3
    sc = res["scenarios"]["step@20/nominal"]
    for k in ("a_w", "vdv", "max_force", "max_stroke", "max_speed", "rms_force"):
        assert k in sc
    # Piped (capsys is no terminal): a status line before each long phase, then the
    # iterations' progress as plain lines, every one of the three (no carriage returns).
    assert "\r" not in err
    for line in ("ambujax optimize: building the problem: the non-isolated reference rides of 1 "
                 "scenario(s)", "ambujax optimize: compiling the objective's gradient (first "
                 "call)...", "ambujax optimize:   compiled and evaluated in ",
                 "optimize: 1/3 iter  objective ", "optimize: 2/3 iter", "optimize: 3/3 iter",
                 "ambujax optimize: final check", "ambujax optimize: 3 iterations in ",
                 "ambujax optimize: robustness check of the optimized design (22 rides"):
        assert line in err, line
    rob = res["robustness"]  # the check of the optimized design, on by default
    assert len(rob["cases"]) == 22 and rob["all_limits_held"] == all(
        c["limits_held"] for c in rob["cases"])
    assert "## Robustness check of the optimized design" in (out / "optimized_design.md"
                                                             ).read_text()
    for name in ("design.toml", "design.json", "convergence.png", "optimized_design.md",
                 "log.jsonl"):
        assert (out / name).exists(), name
    import tomllib

    design = tomllib.loads((out / "design.toml").read_text())
    assert design["variables"]["air_spring.volume"]["unit"] == "m³"
    # Resume with a larger budget continues the same log.
    code, text, _ = _run(capsys, "optimize", "--config", str(cfg), "--out", str(out), "--json",
                         "--max-iter", "5", "--resume", "--no-robustness")
    assert code == 0 and json.loads(text)["iterations"] == 5
    assert "robustness" not in json.loads(text)
    records = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in records if "iteration" in r] == [0, 1, 2, 3, 4]
    assert [r["start_iteration"] for r in records if "run_segment" in r] == [0, 3]
    bad = tmp_path / "bad.toml"
    bad.write_text("[optimise]\n")
    code, _, err = _run(capsys, "optimize", "--config", str(bad), "--out", str(out))
    assert code == 2 and "unknown key(s) optimise" in err


def test_robustness_refuses_a_missing_design_file(capsys, tmp_path):
    code, _, err = _run(capsys, "robustness", "--design", str(tmp_path / "none.toml"))
    assert code == cli.EXIT_BAD_INPUT
    assert f"design file {tmp_path / 'none.toml'} does not exist" in err


@pytest.mark.slow  # the check itself is tested by default in analysis/test_robustness.py
def test_robustness_of_a_design_file(capsys, tmp_path):
    """``ambujax robustness``: the design file's design (a skyhook) in every case, files
    written."""
    design = tmp_path / "sky.toml"
    design.write_text('controller = "skyhook"\n[variables."skyhook.gain"]\nvalue = 2500.0\n'
                      '[variables."air_spring.volume"]\nvalue = 0.008\n'
                      '[variables."air_spring.damping"]\nvalue = 20.0\n')
    out = tmp_path / "rob"
    code, text, err = _run(capsys, "robustness", "--design", str(design), "--duration", "1",
                           "--dt", "0.002", "--json", "--out", str(out))
    assert code == 0, err
    res = json.loads(text)
    assert res["controller"] == "skyhook" and len(res["cases"]) == 22
    assert res["summary"]["all_limits_held"] == all(c["limits_held"] for c in res["cases"])
    assert json.loads((out / "robustness.json").read_text())["cases"] == res["cases"]
    assert "| watt@40/table5 |" in (out / "robustness.md").read_text()


def _records(n, bad=()):
    """`n` optimizer log records, iterations in `bad` rejected; the worst margin moves from
    inside the limits (+0.017) to beyond them (-0.25) half-way (the last record as logs before
    ``worst_margin`` wrote it: ``worst_constraint``, value / limit − 1)."""
    recs = [{"iteration": i, "accepted": False, "step_scale": 0.5} if i in bad else
            {"iteration": i, "accepted": True, "objective": 0.5,
             "worst_margin": 0.017 if i < n // 2 else -0.25} for i in range(n)]
    if recs[-1]["accepted"]:
        recs[-1]["worst_constraint"] = -recs[-1].pop("worst_margin")
    return recs


def test_optimize_progress_piped_gives_plain_periodic_lines():
    """Piped (not a terminal), the iterations' progress is plain lines, no carriage returns: the
    first iteration, every `every`-th, each rejected step and the last; the margin is
    1 − value / limit in %, positive inside every limit (the log's worst_constraint is
    value / limit − 1)."""
    import io as _io

    from ambujax.cli.optimize import _Progress

    stream = _io.StringIO()
    progress = _Progress(20, stream, every=5)
    for rec in _records(20, bad={7}):
        progress(rec)
    progress.close()
    text = stream.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert [line.split()[1] for line in lines] == ["1/20", "5/20", "8/20", "10/20", "15/20",
                                                   "20/20"]
    assert "worst margin (1 - value/limit) +1.7 %" in lines[0]
    assert "worst margin (1 - value/limit) −25.0 %" in lines[-1]
    assert "trial step rejected (step x0.5)" in lines[2]
    # By default a line every tenth of the run (at most every 10 iterations), first and last.
    for total, n in ((3, 3), (20, 11), (150, 16)):
        stream = _io.StringIO()
        progress = _Progress(total, stream)
        for rec in _records(total):
            progress(rec)
        progress.close()
        assert len(stream.getvalue().splitlines()) == n, total


def test_optimize_progress_says_the_last_iteration_of_a_run_that_stops_early():
    """A run that converges before its budget: the last iteration's line still comes (from
    `close`), so the piped output ends with where the run stopped."""
    import io as _io

    from ambujax.cli.optimize import _Progress

    stream = _io.StringIO()
    progress = _Progress(150, stream)
    for rec in _records(23):
        progress(rec)
    progress.close()
    lines = stream.getvalue().splitlines()
    assert lines[-1].split()[1] == "23/150" and lines[-2].split()[1] == "20/150"


def test_optimize_progress_on_a_terminal_is_a_tqdm_bar():
    import io as _io

    from ambujax.cli.optimize import _Progress

    stream = _io.StringIO()
    progress = _Progress(4, stream, tty=True)
    for rec in _records(4):
        progress(rec)
    progress.close()
    text = stream.getvalue()
    assert "\r" in text and "4/4" in text and "100%" in text  # tqdm's bar, redrawn in place
    assert "worst margin (1 - value/limit) −25.0 %" in text


def test_numbers_are_shown_with_four_significant_figures_and_units():
    from ambujax.bench import _fmt
    from ambujax.cli._common import quantity, shown

    assert shown(0.0123456, "m") == ("12.35", "mm")  # lengths in mm
    assert shown(1487.98765, "N") == ("1488", "N")
    assert shown(0.1 + 0.2) == ("0.3", "")  # not 0.30000000000000004
    assert shown(123456.7, "N") == ("1.235e+05", "N")
    assert shown(None, "m") == ("-", "mm") and shown(True) == ("yes", "")
    assert shown(np.int64(7)) == ("7", "") and shown(np.float32(2.5), "s") == ("2.5", "s")
    assert quantity(0.075, "m") == "75 mm" and quantity(None, "s") == "-"
    assert _fmt(0.123456) == "0.1235" and _fmt(None) == "-"  # the bench table's cells


def test_slow_phase_speaks_only_when_slow():
    """The status line of a phase (simulate's first compilation) comes after `after` s, with
    the time it took; a quick phase says nothing."""
    import io as _io
    import time

    from ambujax.cli._common import slow_phase

    stream = _io.StringIO()
    with slow_phase("simulate", "compiling the ride...", after=0.05, stream=stream):
        time.sleep(0.3)
    lines = stream.getvalue().splitlines()
    assert lines[0] == "ambujax simulate: compiling the ride..."
    assert lines[1].startswith("ambujax simulate:   done in 0.") and lines[1].endswith(" s")
    stream = _io.StringIO()
    with slow_phase("simulate", "compiling the ride...", after=5.0, stream=stream):
        pass
    assert stream.getvalue() == ""


@pytest.mark.parametrize("command", ["simulate", "modes"])
@pytest.mark.parametrize("model", ["isolated", "nonisolated"])
def test_config_no_longer_names_the_vehicle_model(capsys, command, model):
    """``--config`` names a file only; the old ``--config MODEL`` of simulate and modes is
    refused, before anything is computed, with one line naming the new spelling."""
    code, out, err = _run(capsys, command, "--config", model, "--duration" if command ==
                          "simulate" else "--speed-kmh", "1")
    assert code == cli.EXIT_BAD_INPUT and out == ""
    assert err.count("\n") == 1 and f"--config {model}" in err and f"use --model {model}" in err
    code, _, err = _run(capsys, command, "--config", "studies/design.toml")
    assert code == cli.EXIT_BAD_INPUT and f"{command} takes no configuration file" in err


def test_help_shows_the_defaults(capsys):
    """Every subcommand's --help gives its options' defaults, sensitivity's too (set in one
    place, the parser class)."""
    with pytest.raises(SystemExit):
        cli.main(["simulate", "--help"])
    text = " ".join(capsys.readouterr().out.split())  # the lines joined as one
    for shown_default in ("--model {nonisolated,isolated} the vehicle",
                          "(default: isolated)", "simulated time (s) (default: 10.0)",
                          "(default: 0.001)", "(default: watt)",
                          "vehicle speed in km/h (default: 20; 60 on iso8608 roads)"):
        assert shown_default in text
    assert "--config" not in text  # the retired spelling is not offered
    assert "--json print the result as JSON (default" not in text  # no flag's False
    for command, default in (("sensitivity", "(default: results/sensitivity)"),
                             ("modes", "(default: 20.0)"),
                             ("optimize", "(default: results/optimize)"),
                             ("robustness", "(default: 8.0)"), ("reproduce", "(default: 10.0)")):
        with pytest.raises(SystemExit):
            cli.main([command, "--help"])
        assert default in " ".join(capsys.readouterr().out.split()), command


def test_simulate_out_error_after_the_ride_keeps_the_ride(capsys, tmp_path, monkeypatch):
    """The output folder fails only after the ride is computed (the disk filled up): the ride's
    figures still reach the terminal, with one line saying what could not be written."""
    import ambujax.io

    def full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(ambujax.io, "write_json", full)
    code, out, err = _run(capsys, "simulate", "--road", "step", "--duration", "2", "--json",
                          "--out", str(tmp_path / "ride"))
    assert code == cli.EXIT_BAD_INPUT
    res = json.loads(out)
    assert res["a_w"] > 0 and res["status"] == "ok"
    assert "No space left on device" in res["write_error"]
    assert "could not write into" in err and "printed above instead" in err
    code, out, err = _run(capsys, "simulate", "--road", "step", "--duration", "2",
                          "--out", str(tmp_path / "ride"))
    assert code == cli.EXIT_BAD_INPUT and "a_w" in out and "No space left on device" in err
