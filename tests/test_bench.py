"""The benchmarks (issue 6): smoke runs at tiny sizes, and the no-recompilation checks.

Timings are never asserted (the machines are shared and noisy): only that every benchmark runs,
returns finite numbers under the expected keys, that its baselines agree with ambujax, and that
the optimizer and the simulator do not recompile when only values change. Every run here uses
`ambujax.bench.TINY`, so the compiled programs are shared between the tests (one compilation
each in this module).
"""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from ambujax import bench as B
from ambujax import cli
from ambujax import simulation as S

ROOT = Path(__file__).resolve().parent.parent


def _script(name):
    """Import ``benchmarks/<name>.py`` by path (the folder is not a package)."""
    path = ROOT / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"_ambujax_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _finite(res, keys):
    missing = [k for k in keys if k not in res]
    assert not missing, f"missing keys {missing}"
    for k in keys:
        assert isinstance(res[k], (int, float)) and math.isfinite(res[k]), (k, res[k])


@pytest.fixture(scope="module")
def optimization():
    return _script("bench_optimize").bench(tiny=True)


@pytest.mark.slow  # builds a whole optimization (the simulator's own no-recompilation test,
# test_simulate.py::test_no_recompilation_for_new_values, runs by default)
def test_optimizer_iterations_do_not_recompile(optimization):
    r = optimization
    _finite(r, ["make_problem_s", "optimize_wall_s", "compile_s", "s_per_iteration",
                "first_iteration_s", "final_check_s", "estimate_150_iterations_s",
                "objective_final"])
    assert r["iterations"] == B.TINY["opt_iter"]
    # Bounded: the initial shape evaluation, the compiled gradient step and the final check.
    assert r["traces_optimize"] <= 3
    # Whatever happened at the first step, later iterations never trace the simulator again.
    assert r["traces_after_second_iteration"] == 0


@pytest.mark.slow
def test_optimizer_second_iteration_does_not_recompile(optimization):
    # (It used to: the first state's scalars were weakly typed, the advanced ones were not.)
    assert optimization["traces_during_iterations"] == 0


@pytest.mark.slow  # compiles the default six-scenario objective
def test_changing_design_values_does_not_retrace():
    from ambujax import params as P

    cfg = B.TINY
    prob = B._problem(cfg["grad_duration"], cfg["dt"], B._quick_scenarios(cfg), True)
    fwd, _ = B._objective_programs(prob)
    v, _ = ravel_pytree(prob.space.initial())
    f0 = float(fwd(v))
    before = S.traces()
    f1 = float(fwd(v + 0.1))
    f2 = float(fwd(v.at[0].add(-0.5)))
    assert S.traces() == before
    assert np.isfinite([f0, f1, f2]).all() and len({f0, f1, f2}) == 3

    # The simulator itself: new physical values and controller gains, same shapes.
    run = B._sim_program(cfg["sim_duration"], cfg["dt"], "float64")
    params = P.Params()
    road = B._bench_road(cfg["sim_duration"])
    speed = jnp.asarray(20 / 3.6)
    a = run(params, road, B.mrac_controller(params), speed).pelvis_wk
    before = S.traces()
    heavier = P.with_payload(params, jnp.asarray([80.0]), jnp.asarray([0.3]), jnp.asarray([0.1]))
    b = run(heavier, road, B.mrac_controller(heavier), speed * 1.5).pelvis_wk
    assert S.traces() == before
    assert not np.allclose(np.asarray(a), np.asarray(b))


@pytest.mark.benchmark  # a benchmark's smoke run: pytest -m benchmark
def test_bench_simulate_tiny():
    r = _script("bench_simulate").bench(tiny=True)
    _finite(r, ["ambujax_passive_compile_s", "ambujax_passive_run_s", "ambujax_mrac_compile_s",
                "ambujax_mrac_run_s", "numpy_loop_passive_run_s", "scipy_rk45_passive_run_s",
                "scipy_rk45_mrac_run_s", "control_forced_response_passive_run_s",
                "ratio_scipy_rk45_over_ambujax_mrac", "ratio_scipy_rk45_over_ambujax_passive",
                "ratio_control_over_ambujax_passive", "ratio_numpy_loop_over_ambujax_passive"])
    _finite(r, [f"bound_{level}_over_floor" for level in B.BOUND_LEVELS]
            + ["passive_save_metrics_speedup"])
    assert r["passive_save_metrics_max_rel_diff"] < 1e-12
    # One trace per controller (0 when an earlier test compiled the same program already).
    assert r["ambujax_passive_traces"] <= 1 and r["ambujax_mrac_traces"] <= 1
    # The baselines compute the same answer (an honest comparison).
    assert r["numpy_loop_passive_max_rel_diff_pelvis_acc"] < 1e-9
    assert r["control_forced_response_passive_max_rel_diff_pelvis_acc"] < 1e-8
    assert r["scipy_rk45_passive_max_rel_diff_pelvis_acc"] < 1e-3
    assert r["scipy_rk45_mrac_max_rel_diff_pelvis_acc"] < 1e-3
    assert r["scipy_rk45_mrac_max_rel_diff_force"] < 1e-3


@pytest.mark.benchmark  # a benchmark's smoke run: pytest -m benchmark
def test_floor_bound_does_the_rides_work():
    """The floor's bound (`_bound_program`) forms the simulator's own drive: its loop records
    what the floor records on the set-up's drive; and its metrics are those of the floor's
    ride, checked on the Wk a_w from the recorded loop by the simulator's filters."""
    from ambujax import Params, comfort

    dur, dt = B.TINY["sim_duration"], B.TINY["dt"]
    stages = B._bound_stages(dur, dt, "float64")
    floor, _ = B._floor_stages(dur, dt, "float64")
    xi, u = stages["bound_drive_s"]()
    want_xi, want_u = floor["floor_one_product_run_s"]()
    for got, want in ((xi, want_xi), (u, want_u)):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=0,
                                   atol=1e-12 * float(np.max(np.abs(want))))
    metrics = stages["bound_metrics_s"]()
    assert all(np.all(np.isfinite(np.asarray(m))) for m in metrics)
    plan = B._plan_program(dur, dt, "float64", fold=False)(
        Params(), B._bench_road(dur), B._controller("sof"), jnp.asarray(20 * B.KMH))
    seg = plan.segments[0]
    rows, offs, sizes, _ = S._output_rows(seg)[0]
    r = plan.r
    out = np.concatenate([xi, u, r[:-1], r[1:]], axis=1) @ np.asarray(rows).T + np.asarray(offs)
    fb = sum(sizes[:-1])
    a_w = np.asarray(S._filter_outputs(jnp.asarray(out[:, fb:]), dt))[:, 0] + out[:, fb - 2]
    assert float(metrics[1]) == pytest.approx(float(comfort.rms(a_w)), rel=1e-10)


@pytest.mark.benchmark  # a benchmark's smoke run: pytest -m benchmark
def test_bench_gradient_tiny():
    r = _script("bench_gradient").bench(tiny=True)
    _finite(r, ["forward_s", "gradient_s", "forward_compile_s", "gradient_compile_s",
                "ratio_gradient_over_forward", "finite_difference_gradient_s",
                "ratio_fd_over_ad_gradient", "fd_vs_ad_max_rel_diff",
                f"gradient_memory_{B.TINY['memory_duration']:g}s_remat_False_MB"])
    assert r["n_design_scalars"] > 10 and r["fd_pairs_timed"] == B.TINY["fd_pairs"]


@pytest.mark.benchmark  # a benchmark's smoke run: pytest -m benchmark
def test_bench_batch_tiny():
    r = _script("bench_batch").bench(tiny=True)
    n = B.TINY["batch_sizes"][0]
    keys = []
    for kind in ("passive", "mrac"):
        key = f"{kind}_float64_{n}"
        keys += [f"sims_per_s_{key}", f"GFLOPs_{key}", f"roofline_fraction_{key}",
                 f"flops_per_sim_{key}"]
        assert r[f"all_finite_{key}"]
        assert r[f"distinct_results_{key}"] == n  # the designs really differ
        assert r[f"flops_per_sim_{key}"] > 0
    _finite(r, keys + [f"dgemm_{B.TINY['gemm_n']}_GFLOPs"])


@pytest.mark.benchmark  # a benchmark's smoke run: pytest -m benchmark
def test_cli_bench_tiny(capsys, tmp_path):
    assert cli.main(["bench", "--tiny", "--json", "--out", str(tmp_path)]) == 0
    captured = capsys.readouterr()
    res = json.loads(captured.out)  # the JSON is all of stdout; the status lines on stderr
    for stage in ("forward: ", "  skyhook: compiling and timing", "batch: ", "done in "):
        assert "ambujax bench: [" in captured.err and stage in captured.err, stage
    assert res["settings"]["controllers"] == list(B.TINY["controllers"])
    # The tiny run times the rides and a batch only (two compiled programs): no design problem.
    assert {"forward", "batch", "rows", "versions"} <= set(res)
    assert "optimization" not in res and "gradient" not in res
    quantities = [row["quantity"] for row in res["rows"]]
    assert len(quantities) == 3 and quantities[0].startswith("skyhook simulation, 0.2 s")
    # On a CPU the batch runs its designs one after another, as a sweep does, and has no
    # GFLOP/s row (XLA's cost analysis counts a map's body once).
    assert any("designs, float64, one after another" in q for q in quantities), quantities
    assert not any("GFLOP" in q for q in quantities), quantities
    for row in res["rows"]:
        assert set(row) >= {"quantity", "ambujax", "baseline", "ratio", "target", "met"}
        assert row["ambujax"] is not None
    assert json.loads((tmp_path / "bench.json").read_text())["tiny"] is True
    assert (tmp_path / "bench.md").read_text().startswith("| quantity |")
    # `ambujax bench` times ambujax alone: the rides' baselines live in benchmarks/.
    assert res["baselines"] is False
    assert res["rows"][0]["baseline"] is None and res["rows"][0]["ratio"] is None
    # The text table too.
    assert cli.main(["bench", "--tiny"]) == 0
    text = capsys.readouterr().out
    assert "| quantity | ambujax | baseline | ratio | target | met |" in text
    assert "baselines not run (python benchmarks/bench_quick.py runs them)" in text


@pytest.mark.benchmark  # a benchmark's smoke run: pytest -m benchmark
def test_bench_quick_tiny_fills_in_the_baselines():
    """benchmarks/bench_quick.py: the same table, the rides against scipy and python-control."""
    res = _script("bench_quick").bench(tiny=True)
    assert res["baselines"] is True
    mrac, passive_scipy, passive_control = res["rows"][:3]
    for row in (mrac, passive_scipy, passive_control):
        assert row["baseline"] is not None and row["ratio"] > 0
        assert math.isclose(row["ratio"], row["baseline"] / row["ambujax"], rel_tol=1e-12)
    assert res["forward"]["scipy_rk45_mrac_max_rel_diff_pelvis_acc"] < 1e-3
    assert "baselines: scipy" in B.table(res)


@pytest.mark.benchmark  # a benchmark's smoke run: pytest -m benchmark
def test_bench_options_tiny():
    """benchmarks/bench_options.py: ambujax's compiler options on and off, the same programs;
    the rides and the floor agree to rounding either way."""
    res = _script("bench_options").bench(tiny=True)
    _finite(res, ["mrac_ride_metrics_run_with_over_without", "floor_with_options_s",
                  "sof_ride_metrics_compile_without_options_s"])
    for name in ("passive_ride_metrics", "sof_ride_metrics", "mrac_ride_metrics", "floor"):
        assert res[f"{name}_max_rel_diff"] < 1e-12, name


@pytest.mark.benchmark  # a benchmark's smoke run: pytest -m benchmark
def test_bench_loop_kernels_tiny():
    """benchmarks/bench_loop_kernels.py: a child benchmark with loop kernels on and off, in
    processes of their own; the two really ran in the two states, and the ratios are of times."""
    res = _script("bench_loop_kernels").bench("bench_simulate.py", ["--no-scipy"], tiny=True)
    (run,) = res["rounds"]
    assert run["on"]["machine"].endswith("loop kernels set"), run["on"]["machine"]
    assert run["off"]["machine"].endswith("loop kernels off"), run["off"]["machine"]
    (ratio,) = res["ratios"]
    assert ratio and all(k.endswith("_s") for k in ratio)
    assert all(math.isfinite(v) and v > 0 for v in ratio.values())


@pytest.mark.slow
def test_bench_compare_tiny():
    """The interleaved before/after benchmark, with one checkout as both versions: it runs,
    and the two copies give the same objective and gradient. Slow (about 60 s: two copies of
    the package compile their own programs)."""
    res = _script("bench_compare").bench(ROOT, ROOT, tiny=True, rides=True)
    _finite(res, ["before_forward_s", "after_gradient_s", "after_ratio_gradient_over_forward",
                  "speedup_gradient", "objective_after", "before_mrac_metrics_s",
                  "after_sof_trajectory_s", "ride_after_over_before_passive_metrics"])
    assert res["objective_rel_diff"] == 0.0
    assert res["gradient_max_rel_diff"] == 0.0


@pytest.mark.slow
def test_bench_processes_tiny():
    """The one-process / two-device / two-process sweep benchmark: every variant runs in its
    own child processes, the two processes join (two global devices, one local each), and all
    variants give the one-device results. Slow (about a minute: five child processes, one
    after another, each compiling its sweep)."""
    res = _script("bench_processes").bench(tiny=True)
    keys = [f"{v}_{k}" for v in ("a", "a1", "b", "c")
            for k in ("first_s", "steady_s", "compile_s", "rides_per_s")]
    keys += [f"{v}_over_a" for v in ("a1", "b", "c")] + ["b_over_a1", "c_over_a1"]
    keys += [f"{v}_max_rel_diff" for v in ("a1", "b", "c")]
    _finite(res, keys)
    expect = {"a": (1, 1, 1, 0), "a1": (1, 1, 1, 1), "b": (2, 2, 1, 1), "c": (2, 1, 2, 1)}
    for v, (devices, local, processes, micro) in expect.items():
        got = tuple(res[f"{v}_{k}"] for k in ("devices", "local_devices", "process_count",
                                             "micro_batch"))
        assert got == (devices, local, processes, micro), (v, got)
        assert res[f"{v}_chunk_size"] == res["points"] and res[f"{v}_n_failed"] == 0, v
        assert res[f"{v}_traces"] == 1, v
    for v in ("a1", "b", "c"):
        assert res[f"{v}_max_rel_diff"] < 1e-12, v
    assert "b_vmap_finished" not in res  # --vmap only
