"""Interoperability (`ambujax.interop`): a ride as an xarray Dataset and a pandas DataFrame, the
linear model as a python-control StateSpace.

The Dataset and the DataFrame must carry the trajectory's arrays unchanged, under named
dimensions with SI units; the StateSpace must reproduce ambujax's own frequency responses
(`ambujax.modes`) and obey kinematics that hold for any vehicle: acceleration = (jω)² ×
displacement, stroke rate = jω × stroke, and a road raised uniformly by h raises the whole
vehicle by h at rest (strokes, suspension deflections and dynamic tyre forces zero).
"""
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ambujax as aj
from ambujax import model as M
from ambujax import modes
from ambujax import simulation as S

aj.use_float64()

control = pytest.importorskip("control")

DURATION = 0.4
CORNERS = ["FL", "FR", "RL", "RR"]
# Each per-sample field's channel dimension and its SI unit, as the quantity is defined.
EXPECTED = {
    "road": ("wheel", "m"), "force_cmd": ("avi", "N"), "force": ("avi", "N"),
    "pelvis_acc": (None, "m/s^2"), "head_acc": (None, "m/s^2"), "pelvis_wk": (None, "m/s^2"),
    "head_wj": (None, "m/s^2"), "comp_rot_acc": ("rotation", "rad/s^2"),
    "stroke": ("avi", "m"), "stroke_rate": ("avi", "m/s"), "patient_disp": ("point", "m"),
    "body_disp": (None, "m"), "suspension": ("wheel", "m"), "tyre_force": ("wheel", "N"),
}


@pytest.fixture(scope="module")
def ride():
    return aj.simulate(aj.Params(), aj.WattHump(start=0.5), aj.Skyhook(2000.0),
                       duration=DURATION)


@pytest.fixture(scope="module")
def failed_ride():
    # A sampled skyhook far too stiff for 1 ms (c dt / m >> 2) blows up.
    return aj.simulate(aj.Params(), aj.Step(), aj.Skyhook(1e7), duration=DURATION,
                       saturation=False)


def test_dataset_dims_coords_units_and_values(ride):
    ds = aj.to_xarray(ride)
    n = ride.t.shape[0]
    assert ds.sizes["time"] == n == round(DURATION / ride.dt)
    np.testing.assert_array_equal(ds["time"].values, np.asarray(ride.t))
    assert ds["time"].attrs["units"] == "s"
    np.testing.assert_allclose(np.diff(ds["time"].values), ride.dt, rtol=1e-12)
    assert list(ds["avi"].values) == CORNERS and list(ds["wheel"].values) == CORNERS
    assert list(ds["point"].values) == ["pelvis", "head"]
    assert list(ds["rotation"].values) == ["pitch", "roll"]
    for name, (dim, unit) in EXPECTED.items():
        da = ds[name]
        assert da.dims == (("time",) if dim is None else ("time", dim)), name
        assert da.attrs["units"] == unit, name
        assert da.attrs["long_name"], name
        np.testing.assert_array_equal(da.values, np.asarray(getattr(ride, name)))
    for name in ds.data_vars:
        assert ds[name].attrs.get("units") and ds[name].attrs.get("long_name"), name
    # Channels are selected by label, not position: the rear-right stroke is column 3.
    np.testing.assert_array_equal(ds["stroke"].sel(avi="RR").values, np.asarray(ride.stroke)[:, 3])
    # The plant state, split by unit, is the trajectory's x under the model's coordinate names.
    assert list(ds["heave_dof"].values) == [d for d in M.ISOLATED_DOFS if d.startswith("z_")]
    np.testing.assert_array_equal(ds["heave"].sel(heave_dof="z_b").values,
                                  np.asarray(ride.body_disp))
    n_dof = len(M.ISOLATED_DOFS)
    i_phi_c = M.ISOLATED_DOFS.index("phi_c")
    np.testing.assert_array_equal(ds["rotation_rate"].sel(rotation_dof="phi_c").values,
                                  np.asarray(ride.x)[:, n_dof + i_phi_c])
    assert ds["heave"].attrs["units"] == "m" and ds["rotation_angle"].attrs["units"] == "rad"
    assert ds.attrs["status"] == S.STATUS_OK and ds.attrs["status_message"] == "ok"
    assert ds.attrs["failed"] == 0 and "comment" not in ds.attrs
    assert ds.attrs["config"] == "isolated" and ds.attrs["dt"] == ride.dt


def test_dataset_writes_to_netcdf(ride, tmp_path):
    import xarray as xr

    path = tmp_path / "ride.nc"
    aj.to_xarray(ride).to_netcdf(path, engine="scipy")
    back = xr.open_dataset(path, engine="scipy")
    np.testing.assert_array_equal(back["tyre_force"].values, np.asarray(ride.tyre_force))
    assert back["pelvis_acc"].attrs["units"] == "m/s^2" and back.attrs["status_word"] == "ok"


def test_dataframe_matches_the_trajectory(ride):
    df = aj.to_pandas(ride)
    n = ride.t.shape[0]
    assert df.index.name == "time" and len(df) == n
    np.testing.assert_array_equal(df.index.values, np.asarray(ride.t))
    for name, (dim, unit) in EXPECTED.items():
        v = np.asarray(getattr(ride, name))
        if dim is None:
            np.testing.assert_array_equal(df[name].values, v)
            assert df.attrs["units"][name] == unit
            continue
        labels = {"avi": CORNERS, "wheel": CORNERS, "point": ["pelvis", "head"],
                  "rotation": ["pitch", "roll"]}[dim]
        for j, label in enumerate(labels):
            col = f"{name}_{label}"
            np.testing.assert_array_equal(df[col].values, v[:, j])
            assert df.attrs["units"][col] == unit
    n_state = 2 * len(M.ISOLATED_DOFS)
    n_cols = sum(1 if d is None else (2 if d in ("point", "rotation") else 4)
                 for d, _ in EXPECTED.values()) + n_state
    assert df.shape == (n, n_cols)
    assert set(df.attrs["units"]) == set(df.columns)
    assert df.attrs["status"] == S.STATUS_OK and df.attrs["time_units"] == "s"


def test_failed_ride_keeps_its_data_and_says_so(failed_ride):
    code = int(failed_ride.status)
    assert code in (S.STATUS_NONFINITE, S.STATUS_DIVERGED)
    ds = aj.to_xarray(failed_ride)
    assert ds.attrs["status"] == code and ds.attrs["failed"] == 1
    assert ds.attrs["status_word"] in ("nonfinite", "diverged")
    assert ds.attrs["status_message"] == S.status_message(code)
    assert "FAILED" in ds.attrs["comment"]
    stroke = np.asarray(failed_ride.stroke)
    assert not np.all(np.isfinite(stroke)) or np.max(np.abs(stroke)) > S.DIVERGENCE_LIMIT
    np.testing.assert_array_equal(ds["stroke"].values, stroke)  # NaN compare equal here
    df = aj.to_pandas(failed_ride)
    assert df.attrs["failed"] == 1 and df.attrs["status"] == code


def test_batch_of_rides_is_refused(ride):
    batch = jax.tree_util.tree_map(lambda a: jnp.stack([a, a]), ride)
    with pytest.raises(ValueError, match=r"traj.status has shape \(2,\).*one at a time"):
        aj.to_xarray(batch)


def test_nonisolated_ride_has_the_7_dof_coordinates():
    tr = aj.simulate(aj.Params(), aj.WattHump(start=0.5), config="nonisolated", duration=0.2)
    ds = aj.to_xarray(tr)
    assert list(ds["heave_dof"].values) == ["z_w_fl", "z_w_fr", "z_w_rl", "z_w_rr", "z_b"]
    assert list(ds["rotation_dof"].values) == ["theta_b", "phi_b"]
    assert ds.attrs["config"] == "nonisolated"


# ------------------------------------------------------------------------------------------------
# StateSpace
# ------------------------------------------------------------------------------------------------

FREQS = np.array([0.3, 1.1, 1.9, 4.7, 9.0, 23.0, 61.0])  # Hz, across the body and wheel modes


def _response(sys_, f):
    return np.asarray(sys_(2j * np.pi * f))  # (outputs, inputs)


def _close(h, ref, rtol=1e-8):
    """Equal to `rtol` relative to the largest entry of each row, taken per input group (road
    heights, motor forces: their units differ), so that entries that are zero in exact
    arithmetic compare at round-off."""
    h, ref = np.atleast_2d(h), np.atleast_2d(ref)
    groups = [slice(0, 4), slice(4, 8)] if ref.shape[-1] == 8 else [slice(None)]
    for g in groups:
        scale = np.max(np.abs(ref[..., g]), axis=-1, keepdims=True)
        assert np.all(scale > 0)
        err = np.abs(h[..., g] - ref[..., g])
        assert np.all(err <= rtol * scale), (err / scale).max()


@pytest.fixture(scope="module")
def plant():
    params = aj.Params()
    return params, aj.to_statespace(params)


def test_statespace_named_signals(plant):
    _, sys_ = plant
    assert isinstance(sys_, control.StateSpace)
    assert sys_.input_labels == [f"road_{c}" for c in CORNERS] + [f"force_{c}" for c in CORNERS]
    out = sys_.output_labels
    for name in ["pelvis_acc", "head_acc", "pelvis_disp", "head_disp", "pitch_acc", "roll_acc",
                 "body_disp"] + [f"{g}_{c}" for g in ("stroke", "stroke_rate", "suspension",
                                                      "tyre_force") for c in CORNERS]:
        assert name in out
    assert sys_.nstates == 20 and sys_.state_labels[4] == "z_b"
    assert sys_.state_labels[10 + 7] == "z_c_dot"


def test_statespace_matches_the_models_frequency_response(plant):
    params, sys_ = plant
    model = M.build_model(params, "isolated")
    ss = M.state_space(model)
    out = sys_.output_labels
    rows = {"pelvis_acc": M.acceleration_output(model, model.patient_rows[:1]),
            "stroke_FL": M.displacement_output(model, model.stroke_rows[:1]),
            "tyre_force_RR": M.tyre_force_output(model)}
    for f in FREQS:
        h = _response(sys_, f)
        for name, o in rows.items():
            k = out.index(name)
            ref_r = np.asarray(modes.frequency_response(ss, o, f, inputs="road"))
            ref_u = np.asarray(modes.frequency_response(ss, o, f, inputs="force"))
            j = 3 if name == "tyre_force_RR" else 0
            _close(h[k, :4], ref_r[j])
            _close(h[k, 4:], ref_u[j])


def test_statespace_matches_the_transmissibility(plant):
    params, sys_ = plant
    speed = 40.0 / 3.6
    k = sys_.output_labels.index("pelvis_disp")
    delay = float(params.geometry.wheelbase) / speed
    ref = np.asarray(modes.transmissibility(params, FREQS, speed=speed))
    for f, r in zip(FREQS, ref):
        h = _response(sys_, f)[k, :4]
        total = h[0] + h[1] + (h[2] + h[3]) * np.exp(-2j * np.pi * f * delay)
        assert abs(abs(total) - r) <= 1e-8 * r


def test_statespace_kinematics(plant):
    _, sys_ = plant
    out = sys_.output_labels
    for f in FREQS:
        s = 2j * np.pi * f
        h = _response(sys_, f)
        # Acceleration is the second derivative of displacement, for the road and the forces.
        _close(h[out.index("pelvis_acc")], s ** 2 * h[out.index("pelvis_disp")])
        _close(h[out.index("head_acc")], s ** 2 * h[out.index("head_disp")])
        for c in CORNERS:
            _close(h[out.index(f"stroke_rate_{c}")], s * h[out.index(f"stroke_{c}")])


def test_statespace_uniform_road_lift_at_rest(plant):
    _, sys_ = plant
    out = sys_.output_labels
    dc = np.asarray(sys_.dcgain())
    lift = dc[:, :4].sum(axis=1)  # all four wheels raised by 1 m, steady state
    for name in ("pelvis_disp", "head_disp", "body_disp"):
        assert lift[out.index(name)] == pytest.approx(1.0, rel=1e-9)
    for g in ("stroke", "suspension", "tyre_force"):
        for c in CORNERS:
            assert abs(lift[out.index(f"{g}_{c}")]) < 1e-9 * (1e5 if g == "tyre_force" else 1)


def test_statespace_nonisolated_and_inputs():
    sys_ = aj.to_statespace(config="nonisolated")
    assert sys_.ninputs == 4 and sys_.nstates == 14
    assert not any(o.startswith("stroke") for o in sys_.output_labels)
    road_only = aj.to_statespace(inputs=("road",))
    forces_only = aj.to_statespace(inputs="force")
    assert road_only.input_labels == [f"road_{c}" for c in CORNERS]
    assert forces_only.input_labels == [f"force_{c}" for c in CORNERS]
    np.testing.assert_array_equal(forces_only.B, aj.to_statespace().B[:, 4:])


def test_statespace_bad_arguments():
    with pytest.raises(ValueError, match=r"config='bogus'.*choose one of 'nonisolated', "
                                         r"'isolated'"):
        aj.to_statespace(config="bogus")
    with pytest.raises(ValueError, match=r"inputs contains 'force' with config='nonisolated'"):
        aj.to_statespace(config="nonisolated", inputs=("road", "force"))
    with pytest.raises(ValueError, match=r"inputs contains 'wind'"):
        aj.to_statespace(inputs=("wind",))
    with pytest.raises(ValueError, match=r"once each"):
        aj.to_statespace(inputs=("road", "road"))


def test_statespace_without_python_control_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "control", None)  # makes `import control` fail
    with pytest.raises(ImportError, match=r"pip install control"):
        aj.to_statespace()
