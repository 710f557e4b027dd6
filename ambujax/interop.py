"""Interoperability: a ride as an `xarray.Dataset` or a `pandas.DataFrame`, the linear model as
a python-control `StateSpace`.

* `to_xarray`: every per-sample array of a `ambujax.Trajectory` as a data variable over the
  dimension ``time`` (the sample times, s) and, for multi-channel signals, one labelled
  dimension: ``avi`` (FL FR RL RR, the four AVI units), ``wheel`` (FL FR RL RR), ``point``
  (pelvis, head), ``rotation`` (pitch, roll), and for the plant state ``heave_dof`` /
  ``rotation_dof`` (the names of `ambujax.model`'s coordinates). Every variable has SI
  ``units`` (spelled as CF / UDUNITS do, like the sweeps' files) and a ``long_name``; the
  ride's outcome is in the attributes.
* `to_pandas`: the same data as one flat table indexed by time, built from `to_xarray`.
* `to_statespace`: the continuous linear model of `ambujax.model` (road heights and motor forces
  in; patient accelerations, AVI strokes, ... out) as a ``control.StateSpace`` with named
  signals. python-control is optional (``pip install 'ambujax[control]'``).
"""

from __future__ import annotations

import numpy as np

from . import model as _model
from . import params as P
from .analysis.sweep.dataset import _udunits
from .simulation import METRICS, STATUS_OK, STATUS_WORDS, status_message, status_word

CORNER_LABELS = tuple(c.upper() for c in _model.CORNERS)
"""Labels of the four corners (the AVI units and the wheels): FL, FR, RL, RR."""

_LABELS = {
    "avi": CORNER_LABELS,
    "wheel": CORNER_LABELS,
    "point": ("pelvis", "head"),
    "rotation": ("pitch", "roll"),
}
"""Labels of the channel dimensions that do not depend on the configuration."""

_DIM_NAMES = {
    "avi": "AVI unit (front left, front right, rear left, rear right)",
    "wheel": "wheel (front left, front right, rear left, rear right)",
    "point": "point of the patient",
    "rotation": "rotation axis",
}

# Trajectory field -> (name of its channel dimension or None, units, long name). Where the same
# quantity has a ride metric (`ambujax.simulation.METRICS`), its unit is read from there.
_FIELDS = {
    "road": ("wheel", "m", "road height under the wheel"),
    "force_cmd": ("avi", METRICS["max_force_cmd"][0], "commanded motor force"),
    "force": ("avi", METRICS["max_force"][0], "applied motor force (after saturation)"),
    "pelvis_acc": (None, METRICS["peak_acc"][0],
                   "vertical acceleration at the patient's pelvis"),
    "head_acc": (None, METRICS["a_w_head"][0], "vertical acceleration at the patient's head"),
    "pelvis_wk": (None, METRICS["a_w"][0], "pelvis acceleration, Wk-weighted (ISO 2631-1)"),
    "head_wj": (None, METRICS["a_w_head"][0], "head acceleration, Wj-weighted (ISO 2631-1)"),
    "comp_rot_acc": ("rotation", "rad/s^2",
                     "angular acceleration of the compartment (of the body, non-isolated)"),
    "stroke": ("avi", METRICS["max_stroke"][0], "AVI stroke (compartment minus body)"),
    "stroke_rate": ("avi", METRICS["max_speed"][0], "AVI stroke rate (motor speed)"),
    "patient_disp": ("point", "m", "vertical displacement of the patient"),
    "body_disp": (None, "m", "body heave at its CG"),
    "suspension": ("wheel", "m", "suspension deflection (body minus wheel)"),
    "tyre_force": ("wheel", "N", "dynamic tyre force (positive: more load)"),
}
"""The per-sample fields of a `Trajectory` that `to_xarray` writes, besides ``t`` and ``x``."""


def _plant_split(config: str):
    """Indices and names of the translational and rotational coordinates of `config`."""
    dofs = _model.ISOLATED_DOFS if config == "isolated" else _model.NONISOLATED_DOFS
    heave = [i for i, d in enumerate(dofs) if d.startswith("z_")]
    rot = [i for i, d in enumerate(dofs) if not d.startswith("z_")]
    return dofs, heave, rot


def to_xarray(traj):
    """A `Trajectory` as an `xarray.Dataset` (host-side; one ride, not a vmapped batch).

    **Dimensions and coordinates:** ``time`` (the sample times ``traj.t``, s), ``avi`` and
    ``wheel`` (FL, FR, RL, RR), ``point`` (pelvis, head), ``rotation`` (pitch, roll), and
    ``heave_dof`` / ``rotation_dof`` (the translational and rotational coordinates of
    `ambujax.model`, e.g. ``z_w_fl`` … ``z_c`` and ``theta_b`` … ``phi_c``).

    **Data variables** (values equal to the trajectory's arrays, same dtype): ``road``,
    ``force_cmd``, ``force``, ``pelvis_acc``, ``head_acc``, ``pelvis_wk``, ``head_wj``,
    ``comp_rot_acc``, ``stroke``, ``stroke_rate``, ``patient_disp``, ``body_disp``,
    ``suspension``, ``tyre_force`` (as `Trajectory` defines them), and the plant state ``x``
    split by unit: ``heave`` (m) and ``heave_rate`` (m/s) over ``heave_dof``, ``rotation_angle``
    (rad) and ``rotation_rate`` (rad/s) over ``rotation_dof``. Each has ``units`` (SI, CF
    spelling: ``m/s^2``) and ``long_name``. The controller's internal state is not included.

    **Attributes:** ``status`` (int code), ``status_word``, ``status_message``, ``failed``
    (1 or 0), ``config``, ``dt`` (s) and ``dt_units``. A failed ride (``status`` not ok) keeps
    its data as simulated — NaN, inf or diverged values — and its ``comment`` says so.

    Raises `ValueError` for a batched trajectory (a ``status`` with more than one element).
    """
    import xarray as xr

    status = np.asarray(traj.status)
    if status.ndim != 0:
        raise ValueError(f"to_xarray: traj.status has shape {status.shape}; this is a batch of "
                         "rides. Convert one at a time: jax.tree_util.tree_map(lambda a: a[i], "
                         "traj) for ride i.")
    t = np.asarray(traj.t)
    n = t.shape[0]
    dofs, heave, rot = _plant_split(traj.config)
    coords = {"time": ("time", t, {"units": "s", "long_name": "time", "axis": "T"})}
    for dim, labels in _LABELS.items():
        coords[dim] = (dim, list(labels), {"long_name": _DIM_NAMES[dim]})
    coords["heave_dof"] = ("heave_dof", [dofs[i] for i in heave],
                           {"long_name": "translational coordinate (vertical, m)"})
    coords["rotation_dof"] = ("rotation_dof", [dofs[i] for i in rot],
                              {"long_name": "rotational coordinate (pitch or roll, rad)"})
    data = {}
    for name, (dim, unit, long) in _FIELDS.items():
        v = np.asarray(getattr(traj, name))
        want = (n,) if dim is None else (n, len(_LABELS[dim]))
        if v.shape != want:
            raise ValueError(f"to_xarray: traj.{name} has shape {v.shape}; a Trajectory of "
                             f"{n} samples has {want}. Pass a Trajectory from ambujax.simulate.")
        data[name] = (("time",) if dim is None else ("time", dim), v,
                      {"units": _udunits(unit), "long_name": long})
    x = np.asarray(traj.x)
    nd = len(dofs)
    if x.shape != (n, 2 * nd):
        raise ValueError(f"to_xarray: traj.x has shape {x.shape}; config {traj.config!r} has "
                         f"{(n, 2 * nd)}. Pass a Trajectory from ambujax.simulate.")
    data["heave"] = (("time", "heave_dof"), x[:, heave],
                     {"units": "m", "long_name": "translational coordinate"})
    data["heave_rate"] = (("time", "heave_dof"), x[:, [nd + i for i in heave]],
                          {"units": "m/s", "long_name": "rate of the translational coordinate"})
    data["rotation_angle"] = (("time", "rotation_dof"), x[:, rot],
                              {"units": "rad", "long_name": "rotational coordinate"})
    data["rotation_rate"] = (("time", "rotation_dof"), x[:, [nd + i for i in rot]],
                             {"units": "rad/s", "long_name": "rate of the rotational coordinate"})
    code = int(status)
    failed = code != STATUS_OK
    attrs = {
        "title": "ambujax ride",
        "config": traj.config,
        "dt": float(traj.dt),
        "dt_units": "s",
        "status": code,
        "status_word": status_word(code),
        "status_message": status_message(code),
        "status_flag_values": np.array(list(STATUS_WORDS), np.int32),
        "status_flag_meanings": " ".join(STATUS_WORDS.values()),
        "failed": int(failed),
    }
    if failed:
        attrs["comment"] = (f"FAILED ride ({status_word(code)}: {status_message(code)}); the "
                            "data are kept as simulated and may hold NaN, inf or diverged "
                            "values: do not read them as a ride.")
    return xr.Dataset(data, coords=coords, attrs=attrs)


def to_pandas(traj):
    """A `Trajectory` as a `pandas.DataFrame`, indexed by time (s, index name ``time``).

    Built from `to_xarray` (the same variables, values and units). One column per scalar
    signal: a single-channel variable keeps its name (``pelvis_acc``); a multi-channel one gets
    one column per label, ``NAME_LABEL`` (``stroke_FL`` … ``stroke_RR``, ``patient_disp_pelvis``,
    ``heave_z_b``), in the Dataset's order. ``df.attrs["units"]`` and
    ``df.attrs["long_names"]`` map every column to its units and long name; the Dataset's
    attributes (``status``, ``status_message``, ``failed``, ``config``, ``dt``, …) are copied into
    ``df.attrs`` as well.
    """
    import pandas as pd

    ds = to_xarray(traj)
    cols, units, longs = {}, {}, {}
    for name, da in ds.data_vars.items():
        if da.dims == ("time",):
            cols[name] = da.values
            units[name] = da.attrs["units"]
            longs[name] = da.attrs["long_name"]
            continue
        dim = da.dims[1]
        for j, label in enumerate(ds[dim].values):
            col = f"{name}_{label}"
            cols[col] = da.values[:, j]
            units[col] = da.attrs["units"]
            longs[col] = f"{da.attrs['long_name']}, {label}"
    df = pd.DataFrame(cols, index=pd.Index(ds["time"].values, name="time"))
    df.attrs.update({k: v for k, v in ds.attrs.items() if not isinstance(v, np.ndarray)})
    df.attrs["time_units"] = "s"
    df.attrs["units"] = units
    df.attrs["long_names"] = longs
    return df


def _corner(prefix):
    return [f"{prefix}_{c}" for c in CORNER_LABELS]


def to_statespace(params=None, config: str = "isolated", *, inputs=None):
    """The linear model of `ambujax.model` as a python-control ``StateSpace`` (float64).

    ``ẋ = A x + B u``, ``y = C x + D u`` with the state ``x = [q, q̇]`` of
    `ambujax.model.state_space` (names: the coordinates ``z_w_fl`` … then ``z_w_fl_dot`` …).

    **Arguments:**

    - `params`: an `ambujax.Params` (default: ``ambujax.Params()``).
    - `config`: ``"isolated"`` (10 DOF, 20 states) or ``"nonisolated"`` (7 DOF, 14 states).
    - `inputs`: which input groups, in order: ``"road"`` — road heights under the wheels
      ``road_FL`` … ``road_RR`` (m) — and/or ``"force"`` — motor forces ``force_FL`` …
      ``force_RR`` (N, positive pushing the compartment up and the body down; isolated only).
      Default: ``("road", "force")`` isolated, ``("road",)`` non-isolated.

    **Outputs**, in order (names as given): ``pelvis_acc``, ``head_acc`` (vertical acceleration
    at the patient, m/s², with the motor forces' and road's direct feedthrough),
    ``pelvis_disp``, ``head_disp`` (m), ``pitch_acc``, ``roll_acc`` (compartment, or body when
    non-isolated, rad/s²), ``body_disp`` (body heave at its CG, m); isolated only ``stroke_FL``
    … ``stroke_RR`` (m) and ``stroke_rate_FL`` … (m/s); then ``suspension_FL`` … (m) and
    ``tyre_force_FL`` … (dynamic tyre forces, N). They are the rows that `ambujax.simulate`
    records in the `Trajectory` fields of the same names (before saturation and sampling).

    **Raises:** `ValueError` for an unknown `config` or `inputs`; `ImportError` when
    python-control is not installed (``pip install control`` or
    ``pip install 'ambujax[control]'``).
    """
    if config not in _model.CONFIGS:
        raise ValueError(f"to_statespace: config={config!r} is not a configuration of the model; "
                         f"choose one of {', '.join(repr(c) for c in _model.CONFIGS)}.")
    isolated = config == "isolated"
    if inputs is None:
        inputs = ("road", "force") if isolated else ("road",)
    if isinstance(inputs, str):
        inputs = (inputs,)
    inputs = tuple(inputs)
    for g in inputs:
        if g not in ("road", "force"):
            raise ValueError(f"to_statespace: inputs contains {g!r}; choose from 'road' "
                             "(road heights, m) and 'force' (motor forces, N).")
    if not inputs or len(set(inputs)) != len(inputs):
        raise ValueError(f"to_statespace: inputs={inputs!r} must name 'road' and/or 'force' "
                         "once each, e.g. inputs=('road', 'force').")
    if "force" in inputs and not isolated:
        raise ValueError("to_statespace: inputs contains 'force' with config='nonisolated', "
                         "which has no motors; use inputs=('road',) or config='isolated'.")
    try:
        import control
    except ImportError as err:
        raise ImportError("to_statespace needs python-control: pip install control (or pip "
                          "install 'ambujax[control]').") from err

    params = P.Params() if params is None else params
    model = _model.build_model(params, config)
    ss = _model.state_space(model)
    outs = [
        (["pelvis_acc"], _model.acceleration_output(model, model.patient_rows[:1])),
        (["head_acc"], _model.acceleration_output(model, model.patient_rows[1:])),
        (["pelvis_disp", "head_disp"], _model.displacement_output(model, model.patient_rows)),
        (["pitch_acc", "roll_acc"],
         _model.acceleration_output(model, model.comp_rotation_rows)),
        (["body_disp"], _model.displacement_output(model, _body_row(model))),
    ]
    if isolated:
        outs += [(_corner("stroke"), _model.displacement_output(model, model.stroke_rows)),
                 (_corner("stroke_rate"), _model.velocity_output(model, model.stroke_rows))]
    outs += [(_corner("suspension"), _model.displacement_output(model, model.suspension_rows)),
             (_corner("tyre_force"), _model.tyre_force_output(model))]
    b_cols = {"road": ss.b_r, "force": ss.b_u}
    a = np.asarray(ss.a, np.float64)
    b = np.concatenate([np.asarray(b_cols[g], np.float64) for g in inputs], axis=1)
    c = np.concatenate([np.asarray(o.c, np.float64) for _, o in outs])
    d = np.concatenate([np.concatenate([np.asarray(o.d_r if g == "road" else o.d_u, np.float64)
                                        for g in inputs], axis=1) for _, o in outs])
    in_names = [n for g in inputs for n in _corner(g)]
    out_names = [n for names, _ in outs for n in names]
    states = list(model.dofs) + [f"{q}_dot" for q in model.dofs]
    return control.StateSpace(a, b, c, d, inputs=in_names, outputs=out_names, states=states,
                              name=f"ambujax_{config}")


def _body_row(model):
    """The (1, n) row of the body's heave coordinate ``z_b``."""
    import jax.numpy as jnp

    i = model.dofs.index("z_b")
    return jnp.zeros((1, model.n_dof), model.mass.dtype).at[0, i].set(1.0)
