"""Sweeps: values against single simulations, Latin hypercube, sharding, failures, files, resume,
compilation count and the command line.

Two sweep structures are compiled in this process (skyhook on the Watt hump, 2 s at 500 Hz):
a 1-D one over ``air_spring.damping`` and a 2-D one over ``motor.peak_force`` x
``skyhook.gain``; every other test reuses one of them (same axis names, controller and chunk
size), so that the file stays fast.
"""

import csv
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr

import ambujax as aj
from ambujax import cli
from ambujax import params as P
from ambujax import simulation as S
from ambujax.analysis import sweep as SW
from ambujax.analysis.sweep import dataset as SWD
from ambujax.analysis.sweep import plan as SWP
from ambujax.analysis.sweep import run as SWR
from ambujax.design import design_space, read_design
from ambujax.design.files import _toml_value

ROOT = Path(__file__).resolve().parents[2]
CASE = SW.Case(road="watt", controller="skyhook", duration=2.0, dt=2e-3)
DAMPINGS = (5.0, 50.0, 500.0, 2000.0, 4000.0)  # 5 points in chunks of 2: 3 chunks, one padded
GRID_2D = {"motor.peak_force": [1488.0, 1e12], "skyhook.gain": [3000.0, 1e9]}
# A 1e9 N s/m skyhook sampled at 500 Hz with a 1e12 N motor (no saturation) is an unstable
# sampled-data loop: that point must diverge, the other three must not be affected.


def _single(params, gain=3000.0):
    """One un-batched simulation of CASE with `params`, and its metrics and margins."""
    traj = S.simulate(params, aj.WattHump(), aj.Skyhook(gain), speed=CASE.speed,
                      duration=CASE.duration, dt=CASE.dt)
    m = {k: float(v) for k, v in S.ride_metrics(traj).items()}
    m["max_force_cmd"] = float(jnp.max(jnp.abs(traj.force_cmd)))
    mo = params.motor
    m["margin_force"] = 1 - m["max_force_cmd"] / float(mo.peak_force)
    m["margin_stroke"] = 1 - m["max_stroke"] / float(mo.stroke_limit)
    m["margin_speed"] = 1 - m["max_speed"] / float(mo.max_speed)
    m["margin_rms_force"] = 1 - m["rms_force"] / float(mo.continuous_force)
    return m, int(traj.status)


def _with(name, value, params=None):
    params = P.Params() if params is None else params
    parts = name.split(".")

    def get(p):
        for part in parts:
            p = getattr(p, part)
        return p

    return eqx.tree_at(get, params, jnp.asarray(value, float))


@pytest.fixture(scope="module")
def run_1d():
    jax.clear_caches()  # from a cleared cache: the sweep must trace its chunk function once
    before, sim_before = SW.chunk_traces(), S.traces()
    ds = SW.sweep(CASE, {"air_spring.damping": list(DAMPINGS)}, chunk_size=2, progress=False)
    return ds, SW.chunk_traces() - before, S.traces() - sim_before


@pytest.fixture(scope="module")
def ds_2d():
    return SW.sweep(CASE, GRID_2D, chunk_size=2, progress=False)


def _lhs_axes():
    return [SW.Axis("motor.peak_force", lower=1000.0, upper=2000.0),
            SW.Axis("skyhook.gain", lower=100.0, upper=1e4, scale="log")]


@pytest.fixture(scope="module")
def ds_lhs():
    return SW.sweep(CASE, _lhs_axes(), method="lhs", samples=8, seed=3, chunk_size=2,
                    progress=False)


def test_1d_sweep_equals_loop_of_single_simulations(run_1d):
    ds, _, _ = run_1d
    assert ds["a_w"].dims == ("air_spring.damping",)
    np.testing.assert_array_equal(ds["air_spring.damping"].values, DAMPINGS)
    assert ds.attrs["n_chunks"] == 3 and ds.attrs["chunk_size"] == 2
    for i, c in enumerate(DAMPINGS):
        ref, status = _single(_with("air_spring.damping", c))
        assert status == S.STATUS_OK and int(ds["status"][i]) == S.STATUS_OK
        assert str(ds["reason"][i].values) == "ok"
        for k, v in ref.items():
            # vmapped and un-batched programs may fuse differently: rounding-level differences.
            np.testing.assert_allclose(float(ds[k][i]), v, rtol=1e-10, atol=1e-13, err_msg=k)
        # Every scalar of ride_metrics (all keys of `ref`) is an output.
        assert set(ref) <= set(ds.data_vars)


def test_single_trace_across_chunks(run_1d):
    ds, traces, sim_traces = run_1d
    assert ds.attrs["chunks_computed"] == 3
    assert traces == 1, f"the chunk function was traced {traces} times for 3 chunks"
    assert sim_traces == 1, f"the simulator was traced {sim_traces} times for 3 chunks"


def test_unstable_point_is_flagged_and_others_unaffected(ds_2d):
    status = ds_2d["status"].values
    assert status.shape == (2, 2)
    assert status[1, 1] in (S.STATUS_DIVERGED, S.STATUS_NONFINITE)
    assert str(ds_2d["reason"].values[1, 1]) == S.status_message(status[1, 1]) != "ok"
    assert ds_2d.attrs["n_failed"] == 1
    for i, peak in enumerate(GRID_2D["motor.peak_force"]):
        for j, gain in enumerate(GRID_2D["skyhook.gain"]):
            if (i, j) == (1, 1):
                continue
            ref, st = _single(_with("motor.peak_force", peak), gain)
            assert st == S.STATUS_OK and status[i, j] == S.STATUS_OK
            assert str(ds_2d["reason"].values[i, j]) == "ok"
            for k, v in ref.items():
                # rounding-level differences between the vmapped and un-batched programs
                np.testing.assert_allclose(float(ds_2d[k].values[i, j]), v, rtol=1e-10,
                                           atol=1e-13, err_msg=f"{k} at {(peak, gain)}")


def test_every_variable_and_coordinate_has_units_and_long_name(ds_2d, ds_lhs):
    for ds in (ds_2d, ds_lhs):
        for name in list(ds.data_vars) + list(ds.coords):
            assert "units" in ds[name].attrs and "long_name" in ds[name].attrs, name
            assert ds[name].attrs["units"] != "unknown", name
    assert ds_2d["motor.peak_force"].attrs["units"] == "N"
    assert ds_2d["skyhook.gain"].attrs["units"] == "N s/m"
    # Every parameter that can be an axis has a unit and a label (from its field metadata).
    for name in P.leaf_names():
        unit, long = SWD._info(name)
        assert unit != "unknown" and long and long != name, name


def test_lhs_samples_in_bounds_and_stratified(ds_lhs):
    n = 8
    assert ds_lhs["a_w"].dims == ("sample",) and ds_lhs.sizes["sample"] == n
    f = ds_lhs["motor.peak_force"].values
    g = ds_lhs["skyhook.gain"].values
    assert np.all((f >= 1000) & (f <= 2000)) and np.all((g >= 100) & (g <= 1e4))
    strata_f = np.floor(n * (f - 1000) / 1000).astype(int)
    strata_g = np.floor(n * np.log(g / 100) / np.log(100)).astype(int)  # log scale
    assert sorted(strata_f) == list(range(n)) and sorted(strata_g) == list(range(n))
    assert np.all(ds_lhs["status"].values == S.STATUS_OK)
    again = SW.sweep(CASE, _lhs_axes(), method="lhs", samples=n, seed=3, chunk_size=2,
                     progress=False)
    np.testing.assert_array_equal(again["a_w"].values, ds_lhs["a_w"].values)
    other = SW.sweep(CASE, _lhs_axes(), method="lhs", samples=n, seed=4, chunk_size=2,
                     progress=False)
    assert not np.array_equal(other["skyhook.gain"].values, g)


_SHARDED = textwrap.dedent("""
    import sys
    import numpy as np
    import jax
    import ambujax
    from ambujax.analysis import sweep as SW
    ambujax.use_float64()
    assert len(jax.devices()) == 4, jax.devices()
    case = SW.Case(road="watt", controller="skyhook", duration=2.0, dt=2e-3)
    ds = SW.sweep(case, {"motor.peak_force": [1488.0, 2000.0], "skyhook.gain": [1000.0, 3000.0]},
                  chunk_size=4, progress=False)
    assert ds.attrs["devices"] == 4 and ds.attrs["chunk_size"] == 4
    assert ds.attrs["micro_batch"] == 1  # the CPU LAPACK deadlock workaround
    np.savez(sys.argv[1], **{k: ds[k].values for k in SW.sweep_outputs()})
""")


@pytest.mark.slow  # one of the suite's heaviest (pytest -m slow runs it)
def test_sharded_over_4_virtual_devices_equals_unsharded(tmp_path):
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4",
               JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    out = tmp_path / "sharded.npz"
    proc = subprocess.run([sys.executable, "-c", _SHARDED, str(out)], env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    one = SW.sweep(CASE, {"motor.peak_force": [1488.0, 2000.0], "skyhook.gain": [1000.0, 3000.0]},
                   chunk_size=2, progress=False)
    assert len(jax.devices()) == 1 and one.attrs["devices"] == 1
    with np.load(out) as sharded:
        for k in SW.sweep_outputs():
            # one point per device against two per call on one device: the same arithmetic
            np.testing.assert_allclose(sharded[k], one[k].values, rtol=1e-12, atol=0, err_msg=k)


def test_netcdf_round_trip_and_csv_rows(ds_2d, tmp_path):
    paths = SW.save(ds_2d, tmp_path, "grid")
    back = xr.open_dataset(paths["netcdf"], engine="scipy")
    try:
        assert back["a_w"].dims == ds_2d["a_w"].dims
        assert dict(back.sizes) == dict(ds_2d.sizes)
        for name in list(ds_2d.data_vars) + list(ds_2d.coords):
            np.testing.assert_array_equal(back[name].values, ds_2d[name].values, err_msg=name)
            assert back[name].attrs["units"] == ds_2d[name].attrs["units"], name
            assert back[name].attrs["long_name"] == ds_2d[name].attrs["long_name"], name
        assert back.attrs["sweep_hash"] == ds_2d.attrs["sweep_hash"]
        assert "diverged" in str(back["reason"].values[1, 1])
    finally:
        back.close()
    with open(paths["csv"]) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == ds_2d["a_w"].size == 4
    assert {"motor.peak_force", "skyhook.gain", "a_w", "margin_stroke", "status",
            "reason"} <= set(rows[0])
    for r in rows:
        i = GRID_2D["motor.peak_force"].index(float(r["motor.peak_force"]))
        j = GRID_2D["skyhook.gain"].index(float(r["skyhook.gain"]))
        # Equal, NaN included: a failed point is NaN in the CSV as in the NetCDF.
        np.testing.assert_array_equal(float(r["a_w"]), float(ds_2d["a_w"].values[i, j]))
        assert np.isnan(float(r["a_w"])) == (int(r["status"]) != S.STATUS_OK)
        assert int(r["status"]) == int(ds_2d["status"].values[i, j])
        assert r["reason"] == str(ds_2d["reason"].values[i, j])


class _Interrupt(Exception):
    pass


def test_resume_after_interruption_skips_done_chunks(run_1d, tmp_path):
    ds_full = run_1d[0]
    folder = tmp_path / "ckpt"
    calls = []

    def stop_after_two(done, total):
        calls.append(done)
        if len(calls) == 2:
            raise _Interrupt

    with pytest.raises(_Interrupt):
        SW.sweep(CASE, {"air_spring.damping": list(DAMPINGS)}, chunk_size=2,
                 checkpoint_dir=folder, progress=stop_after_two)
    assert calls == [2, 4]
    assert sorted(p.name for p in folder.glob("chunk_*.npz")) == ["chunk_000000.npz",
                                                                  "chunk_000001.npz"]
    resumed = SW.sweep(CASE, {"air_spring.damping": list(DAMPINGS)}, checkpoint_dir=folder,
                       progress=False)  # the chunk size comes from the folder
    assert resumed.attrs["chunks_loaded"] == 2 and resumed.attrs["chunks_computed"] == 1
    for k in SW.sweep_outputs():
        np.testing.assert_array_equal(resumed[k].values, ds_full[k].values, err_msg=k)
    again = SW.sweep(CASE, {"air_spring.damping": list(DAMPINGS)}, checkpoint_dir=folder,
                     progress=False)
    assert again.attrs["chunks_loaded"] == 3 and again.attrs["chunks_computed"] == 0
    # Another sweep must not reuse these chunks (nor touch them without overwrite=True).
    with pytest.raises(ValueError, match="already holds an earlier sweep run .*another "
                                         "configuration.*overwrite=True"):
        SW.sweep(CASE, {"air_spring.damping": [1.0, 2.0]}, checkpoint_dir=folder,
                 progress=False)


def test_bad_axis_names_and_values_raise_before_compute():
    before = SW.chunk_traces()
    with pytest.raises(ValueError, match="unknown sweep axis 'air_spring.volme'") as e:
        SW.sweep(CASE, {"air_spring.volme": [0.01]})
    msg = str(e.value)
    for kind in ("'speed'", "'added_mass'", "air_spring.volume", "mrac.lam", "skyhook.gain"):
        assert kind in msg
    with pytest.raises(ValueError, match=r"sweep axis 'mrac.lam': 'mrac.lam' is a tunable of "
                                         r"the controller 'mrac', but the controller here is "
                                         r"'skyhook'; select 'mrac' \(controller = \"mrac\"\) "
                                         r"or use the tunables of 'skyhook' \(skyhook.gain\)"):
        SW.sweep(CASE, {"mrac.lam": [1.0]})
    with pytest.raises(ValueError, match="air_spring.volume.*not physical"):
        SW.sweep(CASE, {"air_spring.volume": [0.005, -0.001]})
    with pytest.raises(ValueError, match=r"speed = \[0\. 5\.\] is out of range; it must be in "
                                         r"\(0, 100\] m/s"):
        SW.sweep(CASE, {"speed": [0.0, 5.0]})
    with pytest.raises(ValueError, match="index"):
        SW.sweep(SW.Case(controller="mrac"), {"mrac.lam[3]": [1.0]})
    with pytest.raises(ValueError, match="lower and upper"):
        SW.sweep(CASE, {"speed": [5.0]}, method="lhs", samples=4)
    with pytest.raises(ValueError, match="controller"):
        SW.Case(controller="pid")
    assert SW.chunk_traces() == before


def test_paper_mrac_design_file_and_added_mass(tmp_path):
    space = design_space()
    case = SW.Case(controller="mrac", load="table5")
    static = SWP._Static(axes=(), controller="mrac", load="table5", duration=1.0, dt=1e-3)
    ride, _, ctrl, _ = SWR._point_ride(static, SWP._base(case, None, {}), {})
    ref = space.controller(space.initial())
    for a, b in zip(jax.tree_util.tree_leaves(ctrl), jax.tree_util.tree_leaves(ref)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-9)  # sigmoid round trip of ref
    np.testing.assert_allclose(ride.compartment.payload_mass, P.table5().compartment.payload_mass)
    # A design file: its hardware and its MRAC settings.
    # A design file lists every variable (one that lacks some is refused: they would default).

    values = {"air_spring.volume": 0.01, "mrac.zeta": [0.8, 0.9, 1.1]}
    (tmp_path / "design.toml").write_text("".join(
        f'[variables."{v.name}"]\nvalue = {_toml_value(values.get(v.name, v.initial))}\n'
        for v in space.variables))
    (tmp_path / "partial.toml").write_text('[variables."air_spring.volume"]\nvalue = 0.01\n')
    with pytest.raises(ValueError, match=r"lacks the design variable\(s\) air_spring.damping"):
        SWP._design_values(tmp_path / "partial.toml", "mrac")
    values = SWP._design_values(tmp_path / "design.toml", "mrac")
    settings = SWP._settings(values, "mrac")
    spec = SWP._resolve_axis("mrac.lam[1]", case, P.Params(), settings)
    mass = SWP._resolve_axis("added_mass", case, P.Params(), settings)
    static = SWP._Static(axes=(spec, mass), controller="mrac", load="table5", duration=1.0,
                        dt=1e-3)
    ride, _, ctrl, _ = SWR._point_ride(static, SWP._base(case, None, values),
                                      {"mrac.lam[1]": jnp.asarray(2.0),
                                       "added_mass": jnp.asarray(100.0)})
    ref = space.controller(space.from_values(read_design(tmp_path / "design.toml")[1]))
    np.testing.assert_allclose(ctrl.zeta, [0.8, 0.9, 1.1], rtol=1e-12)
    np.testing.assert_allclose(ctrl.lam, [np.pi, 2.0, np.pi], rtol=1e-12)
    np.testing.assert_allclose(ctrl.design.mass, ref.design.mass, rtol=1e-12)
    assert float(ride.air_spring.volume) == 0.01
    # The added mass sits at the loaded compartment's CG: the CG does not move.
    loaded = P.compartment_rigid_body(P.table5(_with("air_spring.volume", 0.01)))
    now = P.compartment_rigid_body(ride)
    assert float(now.mass) == pytest.approx(float(loaded.mass) + 100.0, rel=1e-14)
    assert float(now.x) == pytest.approx(float(loaded.x), abs=1e-12)
    assert float(now.y) == pytest.approx(float(loaded.y), abs=1e-12)


def test_chunk_size_from_memory_budget_rounds_to_devices():
    case = SW.Case(controller="skyhook", duration=0.5, dt=1e-3)
    spec = SWP._resolve_axis("speed", case, P.Params(), SWP._settings({}, "skyhook"))
    static = SWP._Static(axes=(spec,), controller="skyhook", load="nominal", duration=0.5,
                        dt=1e-3)
    base = SWP._base(case, None, {})
    pts = {"speed": np.linspace(3.0, 10.0, 100)}
    per = SWR._bytes_per_point(static, base, {"speed": jnp.asarray(3.0)})
    assert per > 500 * 20 * 8  # at least the plant states of 500 samples
    dev = jax.devices()
    assert SWR._choose_chunk(static, base, pts, 100, None, int(3.5 * per), dev) == 3
    assert SWR._choose_chunk(static, base, pts, 100, None, int(3.5 * per), dev * 4) == 4
    assert SWR._choose_chunk(static, base, pts, 100, None, 10 ** 15, dev) == 100
    assert SWR._choose_chunk(static, base, pts, 100, 7, None, dev * 4) == 8
    assert SW.default_memory_budget() > 2 ** 20


def test_progress_bar_on_stderr(capsys):
    SW.sweep(CASE, {"motor.peak_force": [1488.0, 2000.0], "skyhook.gain": [1000.0, 3000.0]},
             chunk_size=2)
    err = capsys.readouterr().err
    # Piped (capsys is no terminal): a plain line per chunk, no carriage returns.
    assert "sweep: 2/4 points" in err and "sweep: 4/4 points" in err
    assert "points/s" in err and "ETA" in err and "\r" not in err


def test_heatmaps_grid_and_lhs(ds_2d, ds_lhs, tmp_path):
    SW.plot_heatmap(ds_2d, "a_w", "skyhook.gain", "motor.peak_force", path=tmp_path / "g.png")
    SW.plot_heatmap(ds_lhs, "a_w", "skyhook.gain", "motor.peak_force", path=tmp_path / "l.png")
    for name in ("g.png", "l.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="not an axis"):
        SW.plot_heatmap(ds_2d, "a_w", "speed", "motor.peak_force")


def _config(tmp_path, sweep_extra="", axis_extra="", heatmaps='["a_w"]'):
    text = textwrap.dedent(f"""
        [sweep]
        road = "watt"
        speed_kmh = 20.0
        controller = "skyhook"
        duration = 2.0
        dt = 0.002
        chunk_size = 2
        metrics = ["a_w", "margin_stroke", "reason"]
        heatmaps = {heatmaps}
        {sweep_extra}

        [[sweep.axis]]
        name = "motor.peak_force"
        values = [1488.0, 2000.0]
        {axis_extra}

        [[sweep.axis]]
        name = "skyhook.gain"
        lower = 1000.0
        upper = 3000.0
        num = 2
    """)
    path = tmp_path / "sweep.toml"
    path.write_text(text)
    return path


def test_cli_sweep_writes_files(tmp_path, capsys):
    cfg = _config(tmp_path)
    out = tmp_path / "out"
    code = cli.main(["sweep", "--config", str(cfg), "--out", str(out), "--json",
                     "--no-progress"])
    res = json.loads(capsys.readouterr().out)
    assert code == 0
    assert res["n_points"] == 4 and res["n_failed"] == 0 and len(res["points"]) == 4
    assert {"motor.peak_force", "skyhook.gain", "a_w", "margin_stroke", "reason",
            "status"} <= set(res["points"][0])
    for name in ("sweep.nc", "sweep.csv", "heatmap_a_w.png", "checkpoints/sweep.json"):
        assert (out / name).is_file(), name
    code = cli.main(["sweep", "--config", str(cfg), "--no-progress"])  # table, no files
    text = capsys.readouterr().out
    assert code == 0 and "a_w" in text and "(m/s^2)" in text


def test_config_unknown_keys_are_named(tmp_path, capsys):
    with pytest.raises(ValueError, match="unknown key.*chunksize.*allowed: .*chunk_size"):
        SW.load_config(_config(tmp_path, sweep_extra="chunksize = 4"))
    with pytest.raises(ValueError, match=r"unknown key.*valus.*\[\[sweep.axis\]\] #1"):
        SW.load_config(_config(tmp_path, axis_extra="valus = [1.0]"))
    code = cli.main(["sweep", "--config", str(_config(tmp_path, sweep_extra="spead = 3"))])
    assert code == 2 and "spead" in capsys.readouterr().err
    with pytest.raises(ValueError, match="unknown output"):
        SW.from_config(SW.load_config(_config(tmp_path, heatmaps='["a_x"]')))
