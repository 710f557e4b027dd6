"""Every entry point refuses bad input early: one table of bad inputs, one test.

Each case of `CASES` is a bad input to one entry point — the Python API (`Params`, `simulate`,
`LoadChange`, `SensorNoise`, the controllers, the roads, `ALSettings`, the design space, the
sweep), the command line (`ambujax.cli.main`) or a TOML file (``ambujax optimize --config``,
``ambujax sweep --config``) — with what it must raise and a regular expression that the message
must match (naming the field or option, and mostly the value). `test_bad_input_is_refused_early`
checks, for every case:

1. the exception's type, exactly (``ValueError`` for bad values, ``TypeError`` for a wrong Python
   type); for a command line, exit code 2 (`ambujax.cli.EXIT_BAD_INPUT`) with the message on
   stderr;
2. that the message matches the case's pattern;
3. that it came before the heavy computation: the simulator was not traced
   (`ambujax.simulation.traces`), nor the sweep's chunk function
   (`ambujax.analysis.sweep.chunk_traces`), and neither was even called (both are replaced by a
   tripwire during the case, so that a bad input that would reach an already compiled program is
   caught too).

Case ids are ``<kind>-<entry point>-<field>-<what is wrong>``: ``api-…`` (Python), ``cli-…``
(command line), ``toml-…`` (config files). Known gaps of the validation layer, in files this
test does not own, are ``xfail(strict=True)`` with the reason ``GAP: …``; a strict xfail fails
as soon as the gap is closed, so the mark must then be removed.
"""

from __future__ import annotations

import collections
import contextlib
import functools
import io
import math
import re
import tempfile
import textwrap
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import ambujax.simulation as S
import ambujax.analysis.sweep as SW
import ambujax.analysis.sweep.run as SWR
from ambujax import cli
from ambujax import comfort
from ambujax import design as D
from ambujax.design.files import _toml_value
from ambujax.analysis import optimize as O
from ambujax import params as P
from ambujax import road as R
from ambujax.controllers import LQR, MRAC, Passive, PolePlacement, Skyhook, design_model

NAN, INF = math.nan, math.inf
NP = r"(np\.float64\()?"
"""The sweep's messages print an axis value with repr (``np.float64(-1.0)`` under NumPy 2)."""
EXIT = "exit code 2"
"""Expected outcome of a command-line case: exit code 2, the pattern on stderr."""


# ----------------------------------------------------------------------------------------------
# Helpers that build the calls of the table (each call takes the test's tmp_path)


def _write(folder: Path, name: str, text: str) -> Path:
    path = Path(folder) / name
    path.write_text(textwrap.dedent(text).lstrip("\n"))
    return path


def _params(**fields) -> P.Params:
    """The paper's vehicle with `fields` ("section__field" or "field" -> value) replaced by
    `eqx.tree_at` (numbers become float arrays; anything else is put in as it is)."""
    p = P.Params()
    for key, value in fields.items():
        parts = key.split("__")
        get = functools.partial(functools.reduce, getattr, parts)
        if isinstance(value, (int, float)):
            value = jnp.asarray(value, float)
        p = eqx.tree_at(lambda q, get=get: get(q), p, value)
    return p


def sim(*, params=None, road=None, controller=None, **kw):
    """`simulate` of a short ride (1 s) with the given arguments (the paper's vehicle on a step,
    passive, by default)."""
    kw.setdefault("duration", 1.0)

    def call(tmp):
        return S.simulate(P.Params() if params is None else params,
                          R.Step() if road is None else road,
                          Passive() if controller is None else controller, **kw)
    return call


def sim_params(**fields):
    """`simulate` of the paper's vehicle with `fields` replaced (see `_params`)."""
    def call(tmp):
        return sim(params=_params(**fields))(tmp)
    return call


def csv_road(text: str):
    """`load_profile_csv` of a file holding `text`."""
    return lambda tmp: R.load_profile_csv(_write(tmp, "road.csv", text))


def run_cli(*argv: str, files: dict | None = None):
    """`ambujax.cli.main(argv)`, ``{tmp}`` in `argv` replaced by the test's folder, `files`
    (name -> text) written there first. Returns ``(exit code, stderr)``; an argparse refusal
    (`SystemExit`) counts with its code."""
    def call(tmp):
        for name, text in (files or {}).items():
            _write(tmp, name, text)
        args = [a.replace("{tmp}", str(tmp)) for a in argv]
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                code = cli.main(args)
            except SystemExit as e:
                code = e.code
        return code, err.getvalue()
    return call


def read_only(call):
    """`call` with every folder read-only: no file can be created (`tempfile.mkstemp` refused
    as the operating system refuses it; the permission bits alone would not stop root). The
    files of the case are written first."""
    from unittest import mock

    def wrapped(tmp):
        real = tempfile.mkstemp

        def refuse(*args, dir=None, **kwargs):
            if dir is not None and Path(dir).resolve().is_relative_to(Path(tmp).resolve()):
                raise PermissionError(13, "Permission denied")
            return real(*args, dir=dir, **kwargs)

        with mock.patch("tempfile.mkstemp", refuse):
            return call(tmp)
    return wrapped


def opt_toml(text: str):
    """An ``ambujax optimize`` design file: `load_config`, then `problem_from_config`."""
    return lambda tmp: O.problem_from_config(O.load_config(_write(tmp, "design.toml", text)))


SWEEP_AXIS = """
[[sweep.axis]]
name = "air_spring.damping"
values = [10.0, 100.0]
"""


def sweep_toml(sweep_keys: str = "", axis: str = SWEEP_AXIS, files: dict | None = None):
    """An ``ambujax sweep`` config (a short passive step ride plus `sweep_keys`, over `axis`;
    `files`, name -> text, written next to it): `load_config`, `from_config`, then `sweep`."""
    keys = textwrap.dedent(sweep_keys).strip()
    base = {"road": '"step"', "controller": '"passive"', "duration": "1.0"}
    text = "\n".join(["[sweep]", *(f"{k} = {v}" for k, v in base.items()
                                   if not re.search(rf"^{k} =", keys, re.M)),
                       keys, textwrap.dedent(axis)])

    def call(tmp):
        for name, content in (files or {}).items():
            _write(tmp, name, content)
        run = SW.from_config(SW.load_config(_write(tmp, "sweep.toml", text)))
        return SW.sweep(run["case"], run["axes"], method=run["method"], samples=run["samples"],
                        seed=run["seed"], chunk_size=run["chunk_size"], progress=False)
    return call


def space(*variables):
    """`DesignSpace.check` of a design space over `variables` (the paper's vehicle)."""
    return lambda tmp: D.design_space(variables).check(loads=("nominal", "table5"), dt=1e-3)


DESIGN_TOML = """
[variables."air_spring.volume"]
value = 0.007
"""
"""A design file that lacks most of the default design variables."""


def _full_design(**values) -> str:
    """A design file with every default variable at its initial value, `values` overriding."""
    lines = []
    for v in D.default_variables():
        x = values.get(v.name.replace(".", "__"), v.initial)
        lines += [f'[variables."{v.name}"]', f"value = {_toml_value(x)}", ""]
    return "\n".join(lines)


def _with_fields(*lines: str) -> str:
    """`_full_design` with `lines` added to the air-spring volume's table."""
    head = '[variables."air_spring.volume"]\n'
    text = _full_design()
    assert head in text
    return text.replace(head, head + "".join(f"{line}\n" for line in lines), 1)


def gap(reason: str):
    """The mark of a known gap of the validation layer (in a file this test does not own)."""
    return pytest.mark.xfail(strict=True, reason=f"GAP: {reason}")


def case(call, expected, pattern, id, marks=()):
    return pytest.param(call, expected, pattern, id=id, marks=marks)


# ----------------------------------------------------------------------------------------------
# The table

CASES = [
    # -- Python API: Params fields (eqx.tree_at), checked by simulate before it compiles ----------
    case(sim_params(suspension__k_front=-24e3), ValueError,
         r"suspension\.k_front = -24000\.0 is out of range; it must be > 0 N/m",
         "api-params-k_front-negative"),
    case(sim_params(compartment__mass=1e9), ValueError,
         r"compartment\.mass = 1000000000\.0 kg is not plausible", "api-params-compartment-1e9"),
    case(sim_params(air_spring__volume=7.25), ValueError,
         r"air_spring\.volume = 7\.25 m³ is not plausible: it must be in \(0, 1\] m³",
         "api-params-volume-litres-for-m3"),
    case(sim_params(suspension__k_front=NAN), ValueError,
         r"suspension\.k_front = nan is not finite", "api-params-k_front-nan"),
    case(sim_params(suspension__c_rear=-1.0), ValueError,
         r"suspension\.c_rear = -1\.0 .*>= 0", "api-params-c_rear-negative"),
    case(sim_params(air_spring__volume=INF), ValueError,
         r"air_spring\.volume = inf is not finite", "api-params-volume-inf"),
    case(sim_params(air_spring__volume=0.0), ValueError,
         r"air_spring\.volume = 0\.0 is out of range; it must be > 0", "api-params-volume-zero"),
    case(sim_params(air_spring__gamma=2.0), ValueError,
         r"air_spring\.gamma = 2\.0 is out of range; it must be in \[1, 1\.67\]",
         "api-params-gamma-above-range"),
    case(sim_params(air_spring__gamma=0.5), ValueError,
         r"air_spring\.gamma = 0\.5 .*\[1, 1\.67\]", "api-params-gamma-below-range"),
    case(sim_params(body__mass=0.0), ValueError, r"body\.mass = 0\.0 .*> 0 kg",
         "api-params-body_mass-zero"),
    case(sim_params(motor__peak_force=-INF), ValueError, r"motor\.peak_force = -inf is not finite",
         "api-params-peak_force-minus-inf"),
    case(sim_params(gravity=0.0), ValueError, r"gravity = 0\.0 is out of range",
         "api-params-gravity-zero"),
    case(sim_params(geometry__wheelbase=NAN), ValueError,
         r"geometry\.wheelbase = nan is not finite",
         "api-params-wheelbase-nan"),
    case(sim_params(geometry__avi_front=NAN), ValueError, r"geometry\.avi_front = nan",
         "api-params-avi_front-nan"),
    case(sim_params(geometry__a1=6.0), ValueError, r"geometry\.a1 = 6\.0 m .*between the axles",
         "api-params-a1-behind-rear-axle"),
    case(sim_params(geometry__avi_width=3.0), ValueError,
         r"AVI rectangle lies outside the track.*geometry\.avi_width",
         "api-params-avi_width-too-wide"),
    case(sim_params(patient__pelvis_dx=50.0), ValueError,
         r"patient's pelvis and head \(at \[50\. +50\.8\] m.*patient\.pelvis_dx",
         "api-params-patient-50m-away"),
    case(lambda tmp: sim(params=P.with_payload(P.Params(), 500.0, 10.0, 0.0))(tmp), ValueError,
         r"compartment's CG lies outside the AVI rectangle.*compartment\.payload_dx",
         "api-params-payload-outside-rectangle"),
    case(lambda tmp: sim(params=P.with_payload(P.Params(), -50.0, 0.0, 0.0))(tmp), ValueError,
         r"compartment\.payload_mass = \[-50\.\] is out of range", "api-params-payload-negative"),
    case(sim_params(suspension__k_front="stiff"), ValueError,
         r"suspension\.k_front = 'stiff' must be a real number", "api-params-k_front-string"),
    case(sim_params(suspension__k_front=jnp.ones(3)), ValueError,
         r"suspension\.k_front has shape \(3,\); it must be a scalar", "api-params-k_front-array"),
    case(sim_params(compartment__cg_dx=5.0), ValueError,
         r"compartment's CG lies outside the AVI rectangle \(offset 5\.0 m forward.*"
         r"compartment\.cg_dx", "api-params-cg_dx-outside-rectangle"),
    case(lambda tmp: P.with_payload(P.Params(), [80.0, 20.0], [0.0], [0.0]), ValueError,
         r"with_payload: mass, dx and dy must be .*got \(2,\), \(1,\), \(1,\)",
         "api-params-with_payload-shapes"),
    case(lambda tmp: P.validate(_params(tyres__k_rear=-1.0)), ValueError,
         r"tyres\.k_rear = -1\.0 is out of range", "api-params-validate-k_rear-negative"),

    # -- Python API: simulate's arguments -----------------------------------------------------
    case(sim(speed=INF), ValueError, r"speed = inf is not finite", "api-simulate-speed-inf"),
    case(sim(speed=NAN), ValueError, r"speed = nan is not finite", "api-simulate-speed-nan"),
    case(sim(speed=-5.0), ValueError, r"speed = -5\.0 is out of range; it must be in \(0, 100\]",
         "api-simulate-speed-negative"),
    case(sim(speed=0.0), ValueError, r"speed = 0\.0 is out of range", "api-simulate-speed-zero"),
    case(sim(speed=150.0), ValueError, r"speed = 150\.0 is out of range.*km/h / 3\.6",
         "api-simulate-speed-kmh-for-ms"),
    case(sim(duration=INF), ValueError, r"duration = inf is not finite",
         "api-simulate-duration-inf"),
    case(sim(duration=NAN), ValueError, r"duration = nan is not finite",
         "api-simulate-duration-nan"),
    case(sim(duration=-1.0), ValueError, r"duration = -1\.0 is out of range; it must be > 0 s",
         "api-simulate-duration-negative"),
    case(sim(duration=0.0), ValueError, r"duration = 0\.0 is out of range",
         "api-simulate-duration-zero"),
    case(sim(duration="long"), ValueError, r"duration = 'long' must be a number of seconds",
         "api-simulate-duration-word"),
    case(sim(duration="10"), ValueError, r"duration = '10'", "api-simulate-duration-numeric-string"),
    case(sim(speed="5"), ValueError, r"speed = '5'", "api-simulate-speed-string"),
    case(sim(speed=jnp.asarray([5.0, 6.0])), ValueError, r"speed .*shape \(2,\)",
         "api-simulate-speed-array"),
    case(sim(duration=1e7), ValueError, r"duration = (1e\+07|10000000\.0)",
         "api-simulate-duration-huge"),
    case(sim(unroll=0), ValueError, r"unroll = 0", "api-simulate-unroll-zero"),
    case(sim(dtype="int32"), ValueError, r"dtype", "api-simulate-dtype-integer"),
    case(sim(dt=0.0), ValueError, r"dt = 0\.0 is out of range; it must be > 0 s",
         "api-simulate-dt-zero"),
    case(sim(dt=NAN), ValueError, r"dt = nan is not finite", "api-simulate-dt-nan"),
    case(sim(dt=-1e-3), ValueError, r"dt = -0\.001 is out of range", "api-simulate-dt-negative"),
    case(sim(dt=INF), ValueError, r"dt = inf is not finite", "api-simulate-dt-inf"),
    case(sim(dt=0.05), ValueError,
         r"dt = 0\.05 s is too coarse .*dt <= 0\.00[0-9]+ s.*allow_coarse_dt",
         "api-simulate-dt-coarse"),
    case(sim(duration=1e-4, dt=1e-3), ValueError,
         r"duration = 0\.0001 s must be at least one sample \(dt = 0\.001 s\)",
         "api-simulate-duration-below-dt"),
    case(sim(config="semi-isolated"), ValueError, r"unknown config 'semi-isolated'",
         "api-simulate-config-unknown"),
    case(sim(config="nonisolated", controller=Skyhook(3000.0)), ValueError,
         r"config='nonisolated' has no AVI motors, so controller Skyhook cannot act",
         "api-simulate-nonisolated-active-controller"),
    case(sim(controller="skyhook"), TypeError,
         r"controller must be an ambujax\.controllers\.Controller, got str",
         "api-simulate-controller-type"),
    case(sim(road="watt"), TypeError, r"road must be an ambujax\.road\.Road, got str",
         "api-simulate-road-type"),
    case(sim(params={"suspension": None}), TypeError, r"params must be ambujax\.Params, got dict",
         "api-simulate-params-type"),
    case(sim(load_change=(1.0, 78.0)), TypeError,
         r"load_change must be an ambujax LoadChange or LoadSchedule, got tuple", "api-simulate-load_change-type"),
    case(sim(noise=0.01), TypeError, r"noise must be an ambujax SensorNoise, got float",
         "api-simulate-noise-type"),
    case(sim(controller=eqx.tree_at(lambda c: c.gain, Skyhook(3000.0), jnp.asarray(NAN))),
         ValueError, r"controller Skyhook\.gain = nan is not finite",
         "api-simulate-controller-leaf-nan"),

    # -- Python API: LoadChange -----------------------------------------------------------------
    case(lambda tmp: S.LoadChange(time=1.0, mass=-5.0, dx=0.0, dy=0.0), ValueError,
         r"LoadChange\.mass = -5\.0 is out of range; it must be > 0 kg",
         "api-loadchange-mass-negative"),
    case(lambda tmp: S.LoadChange(time=1.0, mass=NAN, dx=0.0, dy=0.0), ValueError,
         r"LoadChange\.mass = nan is not finite", "api-loadchange-mass-nan"),
    case(lambda tmp: S.LoadChange(time=NAN, mass=78.0, dx=0.0, dy=0.0), ValueError,
         r"LoadChange\.time = nan must be a finite number of seconds", "api-loadchange-time-nan"),
    case(lambda tmp: S.LoadChange(time="soon", mass=78.0, dx=0.0, dy=0.0), ValueError,
         r"LoadChange\.time = 'soon' must be a finite number", "api-loadchange-time-string"),
    case(lambda tmp: S.LoadChange(time=1.0, mass=78.0, dx=INF, dy=0.0), ValueError,
         r"LoadChange\.dx = inf is not finite", "api-loadchange-dx-inf"),
    case(lambda tmp: S.LoadChange(time=1.0, mass=78.0, dx="front", dy=0.0), ValueError,
         r"LoadChange\.dx = 'front'", "api-loadchange-dx-string"),
    case(sim(load_change=S.LoadChange(time=0.5, mass=78.0, dx=10.0, dy=0.0)), ValueError,
         r"load_change\.dx = 10\.0 is out of range; it must be in \[-1\.4[0-9]*, 1\.4[0-9]*\] m",
         "api-loadchange-10m-outside-rectangle"),
    case(sim(load_change=S.LoadChange(time=0.5, mass=78.0, dx=0.0, dy=-5.0)), ValueError,
         r"load_change\.dy = -5\.0 is out of range", "api-loadchange-dy-outside-rectangle"),
    case(sim(load_change=S.LoadChange(time=20.0, mass=78.0, dx=0.0, dy=0.0)), ValueError,
         r"load_change\.time = 20\.0 s must lie inside the ride \(0, 1\) s",
         "api-loadchange-time-after-ride"),
    case(sim(load_change=S.LoadChange(time=-1.0, mass=78.0, dx=0.0, dy=0.0)), ValueError,
         r"load_change\.time = -1\.0 s must lie inside the ride", "api-loadchange-time-negative"),

    # -- Python API: SensorNoise ----------------------------------------------------------------
    case(lambda tmp: S.SensorNoise(std=(-0.1, 0, 0, 0, 0, 0)), ValueError,
         r"SensorNoise\.std = \[-0\.1 +0\. .*is out of range; it must be >= 0",
         "api-noise-std-negative"),
    case(lambda tmp: S.SensorNoise(bias=(NAN, 0, 0, 0, 0, 0)), ValueError,
         r"SensorNoise\.bias = \[nan .*is not finite", "api-noise-bias-nan"),
    case(lambda tmp: S.SensorNoise(seed=1.5), ValueError,
         r"SensorNoise\.seed = 1\.5 must be a whole number", "api-noise-seed-float"),
    case(lambda tmp: S.SensorNoise(std=(0.1, 0.1, 0.1)), ValueError,
         r"SensorNoise\.std has shape \(3,\); .*shape \(6,\)", "api-noise-std-shape"),

    # -- Python API: controllers --------------------------------------------------------------
    case(lambda tmp: Skyhook(INF), ValueError, r"Skyhook\.gain = inf is not finite",
         "api-skyhook-gain-inf"),
    case(lambda tmp: Skyhook(-100.0), ValueError,
         r"Skyhook\.gain = -100\.0 is out of range; it must be >= 0 N s/m\. It is a damper",
         "api-skyhook-gain-negative"),
    case(lambda tmp: Skyhook(NAN), ValueError, r"Skyhook\.gain = nan is not finite",
         "api-skyhook-gain-nan"),
    case(lambda tmp: Skyhook(jnp.ones(3)), ValueError, r"Skyhook gain has shape \(3,\)",
         "api-skyhook-gain-shape"),
    case(lambda tmp: Skyhook("soft"), ValueError, r"Skyhook\.gain = 'soft' must be a number",
         "api-skyhook-gain-string"),
    case(lambda tmp: MRAC.from_params(gamma_x="fast"), ValueError,
         r"MRAC\.gamma_x = 'fast' must be a number", "api-mrac-gamma_x-string"),
    case(lambda tmp: MRAC.from_params(uncertainty=-0.2), ValueError,
         r"MRAC uncertainty = -0\.2 is out of range; it must be >= 0",
         "api-mrac-uncertainty-negative"),
    case(lambda tmp: MRAC.from_params(gamma_x=-1.0), ValueError,
         r"MRAC\.gamma_x = -1\.0 is out of range; it must be >= 0", "api-mrac-gamma_x-negative"),
    case(lambda tmp: MRAC.from_params(gamma_theta=INF), ValueError,
         r"MRAC\.gamma_theta = inf is not finite", "api-mrac-gamma_theta-inf"),
    case(lambda tmp: MRAC.from_params(lam=0.0), ValueError,
         r"MRAC\.lam = \[0\. 0\. 0\.\] is out of range; it must be > 0 rad/s", "api-mrac-lam-zero"),
    case(lambda tmp: MRAC.from_params(zeta=(1.0, NAN, 1.0)), ValueError,
         r"MRAC\.zeta = \[ *1\. +nan +1\.\] is not finite", "api-mrac-zeta-nan"),
    case(lambda tmp: MRAC.from_params(sigma=-0.1), ValueError, r"MRAC\.sigma = -0\.1",
         "api-mrac-sigma-negative"),
    case(lambda tmp: MRAC.from_params(n_preview=-1), ValueError, r"MRAC\.n_preview = -1 is out of range; it must be a whole number >= 0\. 0: no preview",
         "api-mrac-n_preview-negative"),
    case(lambda tmp: MRAC.from_params(n_preview=2.5), ValueError,
         r"MRAC\.n_preview = 2\.5 must be a whole number", "api-mrac-n_preview-fraction"),
    case(lambda tmp: PolePlacement.from_params(P.Params(), omega=-1.0), ValueError,
         r"PolePlacement omega = \[-1\.0, -1\.0, -1\.0\] rad/s must be > 0",
         "api-pole-omega-negative"),
    case(lambda tmp: PolePlacement.from_params(P.Params(), zeta=NAN), ValueError,
         r"PolePlacement zeta = \[nan, nan, nan\] is not finite", "api-pole-zeta-nan"),
    case(lambda tmp: PolePlacement.from_poles(design_model(P.Params()), [[-1.0, 2.0]] * 3),
         ValueError,
         r"PolePlacement poles = .* must all have negative real parts",
         "api-pole-poles-unstable"),
    case(lambda tmp: LQR.from_params(P.Params(), stroke_scale=-0.01), ValueError,
         r"LQR stroke_scale = -0\.01 must be a positive finite number",
         "api-lqr-stroke_scale-negative"),
    case(lambda tmp: LQR.from_params(P.Params(), force_scale=INF), ValueError,
         r"LQR force_scale = inf must be a positive finite number", "api-lqr-force_scale-inf"),
    case(lambda tmp: LQR(design_model(P.Params()), 1.0, 1.0, 0.0), ValueError,
         r"LQR r_force = \[0\.0, 0\.0, 0\.0\] must be > 0", "api-lqr-r_force-zero"),
    case(lambda tmp: LQR(design_model(P.Params()), -1.0, 1.0, 1.0),
         ValueError, r"LQR q_stroke = \[-1\.0, -1\.0, -1\.0\] must be >= 0",
         "api-lqr-q_stroke-negative"),
    case(lambda tmp: LQR.from_params(P.Params(), iterations=0), ValueError,
         r"LQR iterations = 0 must be >= 1", "api-lqr-iterations-zero"),
    case(lambda tmp: LQR.from_params(P.Params(), iterations=2.5), ValueError,
         r"LQR iterations = 2\.5 must be a whole number", "api-lqr-iterations-fraction"),

    # -- Python API: comfort metrics ----------------------------------------------------------
    case(lambda tmp: comfort.weight(np.zeros(10), -1e-3, "Wk"), ValueError,
         r"dt = -0\.001 is out of range; it must be > 0 s", "api-comfort-weight-dt-negative"),
    case(lambda tmp: comfort.vdv(np.ones(10), 0.0), ValueError,
         r"dt = 0\.0 is out of range; it must be > 0 s", "api-comfort-vdv-dt-zero"),
    case(lambda tmp: comfort.vdv(np.ones(10), NAN), ValueError, r"dt = nan is not finite",
         "api-comfort-vdv-dt-nan"),
    case(lambda tmp: comfort.mtvv(np.ones(10), 1e-3, tau=1e-4), ValueError,
         r"tau = 0\.0001 s is shorter than one sample", "api-comfort-mtvv-tau-below-dt"),
    case(lambda tmp: comfort.weighting_response("Wz", 1.0), ValueError,
         r"Unknown frequency weighting 'Wz'", "api-comfort-weighting-unknown"),
    case(lambda tmp: comfort.comfort_class(NAN), ValueError, r"a_w is NaN",
         "api-comfort-class-nan"),
    case(lambda tmp: comfort.comfort_class(-1.0), ValueError,
         r"a_w = -1\.0 m/s² is negative", "api-comfort-class-negative"),

    # -- Python API: roads --------------------------------------------------------------------
    case(lambda tmp: R.ISO8608("Z"), ValueError,
         r"unknown ISO 8608 road class 'Z'; valid classes are A, B, C", "api-road-iso8608-class"),
    case(lambda tmp: R.ISO8608(g_d_n0=-1e-6), ValueError, r"ISO8608\.g_d_n0 = -1e-06 is out of range; it must be >= 0 m³",
         "api-road-iso8608-g_d_n0-negative"),
    case(lambda tmp: R.ISO8608(seed=1.5), ValueError, r"ISO8608\.seed must be an integer",
         "api-road-iso8608-seed-float"),
    case(lambda tmp: R.ISO8608(n_max=NAN), ValueError,
         r"ISO8608\.n_max = nan is not finite; it must be > 0 cycles/m", "api-road-iso8608-n_max-nan"),
    case(lambda tmp: R.Step(height=NAN), ValueError,
         r"Step\.height = nan is not finite; it must be a finite number \(m\)",
         "api-road-step-height-nan"),
    case(lambda tmp: R.Step(ramp=-0.1), ValueError, r"Step\.ramp = -0\.1 is out of range; it must be >= 0 m",
         "api-road-step-ramp-negative"),
    case(lambda tmp: R.WattHump(length=3.7, height=2.0), ValueError,
         r"WattHump\.height must be <= length/2 = 1\.85 m .*\(got 2\.0 m\)",
         "api-road-watt-height-above-half-length"),
    case(lambda tmp: R.WattHump(length=0.0), ValueError, r"WattHump\.length = 0\.0 is out of range; it must be > 0 m",
         "api-road-watt-length-zero"),
    case(lambda tmp: R.WattHump(start=-1.0), ValueError,
         r"WattHump\.start = -1\.0 is out of range; it must be >= 0 m\. \(The vehicle starts at rest",
         "api-road-watt-start-behind"),
    case(lambda tmp: R.Step(start=0.0), ValueError,
         r"Step\.start = 0 m with ramp = 0 m would put the front wheels on top of an ideal step",
         "api-road-step-at-the-start"),
    case(lambda tmp: R.ISO8608(run_in=0.0), ValueError,
         r"ISO8608\.run_in = 0\.0 is out of range; it must be > 0 m", "api-road-iso8608-run-in-zero"),
    case(lambda tmp: R.ISO8608(track=NAN), ValueError,
         r"ISO8608\.track = nan is not finite; it must be > 0 m", "api-road-iso8608-track-nan"),
    case(lambda tmp: R.ISO8608(coherence="coherent"), ValueError,
         r"ISO8608\.coherence must be 'isotropic', 'independent', 'identical' or a number",
         "api-road-iso8608-coherence-unknown"),
    case(lambda tmp: R.load_profile_csv(Path(tmp) / "missing.csv"), ValueError,
         r"road profile '.*missing\.csv' does not exist", "api-road-csv-missing"),
    case(csv_road("position,height\n0,0\n1,0.01\n"), ValueError,
         r"road\.csv: line 1: header 'position,height' is not recognised",
         "api-road-csv-bad-header"),
    case(csv_road("x,z_left,z_right\n0,0,0\n1,nan,0\n"), ValueError,
         r"road\.csv: line 3, column 2 \('z_left'\): value 'nan' is not finite",
         "api-road-csv-nan-value"),
    case(csv_road("x,z\n0,0\n1,bump\n"), ValueError,
         r"line 3, column 2 \('z'\): 'bump' is not a number", "api-road-csv-word"),
    case(csv_road("x,z\n0,0\n2,0.01\n1,0\n"), ValueError,
         r"line 4, column 1 \('x'\): x = 1\.0 is not greater than x = 2\.0",
         "api-road-csv-x-not-increasing"),
    case(lambda tmp: R.parse_road("gravel"), ValueError, r"unknown road 'gravel'; accepted forms",
         "api-road-spec-unknown"),
    case(lambda tmp: R.parse_road("iso8608:C:x"), ValueError,
         r"road 'iso8608:C:x': seed 'x' is not an integer", "api-road-spec-seed"),

    # -- Python API: the optimizer's settings (ALSettings) ------------------------------------
    case(lambda tmp: O.ALSettings(penalty0=-1.0), ValueError,
         r"ALSettings\.penalty0 = -1\.0 is out of range; it must be > 0",
         "api-alsettings-penalty0-negative"),
    case(lambda tmp: O.ALSettings(inner=0), ValueError,
         r"ALSettings\.inner = 0 is out of range; it must be a whole number >= 1",
         "api-alsettings-inner-zero"),
    case(lambda tmp: O.ALSettings(inner=2.0), ValueError,
         r"ALSettings\.inner = 2\.0 must be a whole number", "api-alsettings-inner-float"),
    case(lambda tmp: O.ALSettings(method="sgd"), ValueError,
         r"ALSettings\.method = 'sgd' is not one of 'adam', 'lbfgs'",
         "api-alsettings-method-unknown"),
    case(lambda tmp: O.ALSettings(lr_decay=1.5), ValueError,
         r"ALSettings\.lr_decay = 1\.5 is out of range; it must be in \(0, 1\]",
         "api-alsettings-lr_decay-above-1"),
    case(lambda tmp: O.ALSettings(learning_rate="0.1"), ValueError,
         r"ALSettings\.learning_rate = '0\.1' must be a number",
         "api-alsettings-learning_rate-string"),
    case(lambda tmp: O.ALSettings(penalty0=100.0, max_penalty=10.0), ValueError,
         r"ALSettings\.max_penalty = 10\.0 is out of range; it must be >= 100",
         "api-alsettings-max_penalty-below-penalty0"),

    # -- Python API: design variables, design spaces, design files -----------------------------
    case(lambda tmp: D.Variable("air_spring.volume", 0.03, 0.002, 0.007), ValueError,
         r"design variable air_spring\.volume: upper bound must exceed lower bound",
         "api-design-variable-upper-below-lower"),
    case(lambda tmp: D.Variable("air_spring.damping", 0.0, 5000.0, 10.0, "log"), ValueError,
         r"design variable air_spring\.damping: a log-scaled variable needs a positive lower",
         "api-design-variable-log-lower-zero"),
    case(lambda tmp: D.Variable("air_spring.volume", 0.002, 0.03, 0.05), ValueError,
         r"design variable air_spring\.volume: initial value 0\.05 must lie strictly inside",
         "api-design-variable-initial-outside"),
    case(lambda tmp: D.Variable("air_spring.volume", 0.002, 0.03, 0.007, "cubic"), ValueError,
         r"design variable air_spring\.volume: scale 'cubic'", "api-design-variable-scale"),
    case(lambda tmp: D.Variable("air_spring.volume", NAN, 0.03, 0.007), ValueError,
         r"air_spring\.volume.*nan", "api-design-variable-lower-nan"),
    case(lambda tmp: D.Variable("air_spring.volume", "small", 0.03, 0.007), ValueError,
         r"air_spring\.volume.*lower.*'small'", "api-design-variable-lower-string"),
    case(lambda tmp: D.Variable("mrac.lam", (1.0, 2.0), 20.0, (3.0, 3.0, 3.0)), ValueError,
         r"mrac\.lam.*lower.*shape \(2,\)", "api-design-variable-lower-shape"),
    case(lambda tmp: D.make_problem(D.design_space(
            (D.Variable("mrac.lam", 0.6, 20.0, (3.0, 3.0)),)), duration=1.0), ValueError,
         r"mrac\.lam.*shape \(2,\).*\(3,\)", "api-design-make_problem-mrac-lam-shape"),
    case(lambda tmp: D.make_problem(scenarios=(D.Scenario("watt", "fast"),), duration=1.0),
         ValueError, r"speed_kmh = 'fast'", "api-design-make_problem-scenario-speed-string"),
    case(space(D.Variable("suspension.k_front", -1000.0, 50e3, 24e3)), ValueError,
         r"suspension\.k_front at its lower bound -1000\.0 .*suspension\.k_front = -1000\.0 is "
         r"out of range; it must be > 0 N/m", "api-design-space-k_front-lower-negative"),
    case(space(D.Variable("air_spring.volume", 0.0, 0.03, 0.007)), ValueError,
         r"air_spring\.volume at its lower bound 0\.0 .*air_spring\.volume = 0\.0 is out of range",
         "api-design-space-volume-lower-zero-linear"),
    case(space(D.Variable("air_spring.gamma", 1.2, 1.9, 1.4)), ValueError,
         r"air_spring\.gamma at its upper bound 1\.9 .*\[1, 1\.67\]",
         "api-design-space-gamma-upper-out-of-range"),
    case(space(D.Variable("mrac.gamma_x", -1.0, 1e8, 3e6)), ValueError,
         r"design variable mrac\.gamma_x: its lower bound is not allowed: mrac\.gamma_x = -1\.0",
         "api-design-space-gamma_x-lower-negative"),
    case(space(D.Variable("air_spring.volume", 1e-6, 0.03, 0.007, "log")), ValueError,
         r"air_spring\.volume at its lower bound 1e-06 .*dt = 0\.001 s is too coarse",
         "api-design-space-volume-lower-breaks-dt-rule"),
    case(lambda tmp: D.design_space((D.Variable("suspension.k_middle", 1.0, 2.0, 1.5),)),
         ValueError, r"unknown design variable 'suspension\.k_middle'",
         "api-design-space-unknown-variable"),
    case(lambda tmp: D.make_problem(D.design_space(
            (D.Variable("suspension.k_front", -1000.0, 50e3, 24e3),)), duration=1.0), ValueError,
         r"suspension\.k_front at its lower bound -1000\.0", "api-design-make_problem-bad-bounds"),
    case(lambda tmp: D.make_problem(scenarios=(D.Scenario("watt", 0.0),), duration=1.0),
         ValueError, r"speed_kmh = 0\.0 is out of range", "api-design-make_problem-speed-zero"),
    case(lambda tmp: D.make_problem(duration=1.0, dt=0.05), ValueError,
         r"dt = 0\.05 s is too coarse", "api-design-make_problem-dt-coarse"),
    case(lambda tmp: D.make_problem(scenarios=(("watt", 20.0),), duration=1.0), TypeError,
         r"scenarios\[0\] must be an ambujax\.design\.Scenario, got tuple",
         "api-design-make_problem-scenario-type"),
    case(lambda tmp: D.design_space().from_values({"air_spring.volume": 1.0}), ValueError,
         r"design value of 'air_spring\.volume' = 1\.0 is not strictly inside its bounds",
         "api-design-from_values-outside-bounds"),
    case(lambda tmp: D.read_design(_write(tmp, "design.toml", DESIGN_TOML)), ValueError,
         r"lacks the design variable\(s\) air_spring\.damping, mrac\.gamma_r",
         "api-design-read_design-missing-variable"),
    case(lambda tmp: D.read_design(Path(tmp) / "nowhere.toml"), ValueError,
         r"design file .*nowhere\.toml does not exist", "api-design-read_design-missing-file"),
    case(lambda tmp: D.read_design(_write(tmp, "design.toml", _full_design(
            air_spring__damping=NAN))), ValueError,
         r"variable 'air_spring\.damping' value = nan is not finite", "api-design-read_design-nan"),
    case(lambda tmp: D.read_design(_write(tmp, "design.toml",
                                          'controlller = "mrac"\n' + _full_design())), ValueError,
         r"design file .*design\.toml: unknown key\(s\) controlller in the file; allowed: "
         r"controller, variables", "api-design-read_design-unknown-top-level-key"),
    case(lambda tmp: D.read_design(_write(tmp, "design.toml", _with_fields("lowr = 0.002"))),
         ValueError, r"design file .*design\.toml: unknown key\(s\) lowr in variable "
         r"'air_spring\.volume'; allowed: lower, scale, unit, upper, value",
         "api-design-read_design-unknown-field"),
    case(lambda tmp: D.read_design(_write(tmp, "design.toml",
                                          _with_fields("lower = 0.03", "upper = 0.002"))),
         ValueError, r"variable 'air_spring\.volume' has lower = 0\.03 > upper = 0\.002",
         "api-design-read_design-lower-above-upper"),
    case(lambda tmp: D.read_design(_write(tmp, "design.toml",
                                          _with_fields("lower = 0.01", "upper = 0.03"))),
         ValueError, r"variable 'air_spring\.volume' value 0\.00724994 lies outside its bounds "
         r"\[0\.01, 0\.03\]", "api-design-read_design-value-outside-bounds"),
    case(lambda tmp: D.read_design(_write(tmp, "design.toml", "controller = \n")), ValueError,
         r"design file .*design\.toml is not valid TOML", "api-design-read_design-toml-syntax"),
    case(lambda tmp: D.read_design(_write(tmp, "design.json", '{"controller": "mrac", "des')),
         ValueError, r"design file .*design\.json is not valid JSON \(truncated\?\)",
         "api-design-read_design-json-truncated"),

    # -- Python API: sweeps (Case, Axis, sweep) -----------------------------------------------
    case(lambda tmp: SW.Case(speed=0.0), ValueError, r"Case\.speed = 0\.0 is out of range; it must be in \(0, 100\] m/s",
         "api-sweep-case-speed-zero"),
    case(lambda tmp: SW.Case(dt=NAN), ValueError, r"Case\.dt = nan is not finite; it must be > 0 s",
         "api-sweep-case-dt-nan"),
    case(lambda tmp: SW.sweep(SW.Case(controller="skyhook", design={"skyhook.gain": -1.0}),
                              {"speed": [5.0]}), ValueError,
         r"Skyhook\.gain = -1\.0 is out of range; it must be >= 0 N s/m",
         "api-sweep-case-skyhook-gain-negative"),
    case(lambda tmp: SW.Case(controller="pid"), ValueError,
         r"unknown controller 'pid'; the registered controllers are passive, skyhook, sof, pole, "
         "lqr, mrac", "api-sweep-case-controller-unknown"),
    case(lambda tmp: SW.Axis("speed", values=(5.0, NAN)), ValueError,
         r"axis 'speed': values = \[ 5\. nan\] is not finite", "api-sweep-axis-value-nan"),
    case(lambda tmp: SW.Axis("speed", lower=10.0, upper=1.0, num=3), ValueError,
         r"axis 'speed': upper = 1\.0 must exceed lower = 10\.0",
         "api-sweep-axis-upper-below-lower"),
    case(lambda tmp: SW.sweep(SW.Case(controller="skyhook", design={"skyhook.gain": "soft"}),
                              {"speed": [5.0]}), ValueError,
         r"Case\.design\['skyhook\.gain'\] = 'soft' must be a number",
         "api-sweep-case-skyhook-gain-string"),
    case(lambda tmp: SW.Axis("speed", values="abc"), ValueError, r"axis 'speed': values",
         "api-sweep-axis-values-string"),
    case(lambda tmp: SW.sweep(SW.Case(controller="passive", duration=1.0), {"speed": [5.0]},
                              progress="yes"), ValueError,
         r"progress must be True, False or a callable", "api-sweep-progress-type"),
    case(lambda tmp: SW.sweep(SW.Case(controller="passive", duration=1.0), {"speed": [5.0]},
                              progress=False, micro_batch=0), ValueError,
         r"micro_batch = 0 is out of range; it must be a whole number >= 1", "api-sweep-micro_batch-zero"),
    case(lambda tmp: SW.sweep(SW.Case(controller="passive", duration=1.0),
                              [SW.Axis("speed", lower=5.0, upper=6.0)], method="lhs", samples=2,
                              seed=1.5, progress=False), ValueError,
         r"seed = 1\.5 must be a whole number", "api-sweep-seed-float"),
    case(lambda tmp: SW.sweep(SW.Case(controller="passive", duration=1.0), {"speed": [5.0]},
                              progress=False,
                              checkpoint_dir=_write(tmp, "taken", "a file\n")), ValueError,
         r"checkpoint_dir .*taken", "api-sweep-checkpoint_dir-is-a-file"),
    case(lambda tmp: SW.sweep("watt", {"speed": [5.0]}, progress=False), TypeError,
         r"case must be an ambujax\.analysis\.sweep\.Case, got str", "api-sweep-case-type"),
    case(lambda tmp: SW.sweep(SW.Case(controller="passive", duration=1.0), {"speed": [0.0, 5.0]},
                              progress=False), ValueError,
         r"speed = \[0\. 5\.\] is out of range", "api-sweep-speed-zero"),
    case(lambda tmp: SW.sweep(SW.Case(controller="passive", duration=1.0),
                              {"air_spring.volume": [-1.0]}, progress=False), ValueError,
         rf"sweep axis 'air_spring\.volume': the value {NP}-1\.0\)? is not physical: "
         r"air_spring\.volume = -1\.0", "api-sweep-volume-negative"),
    case(lambda tmp: SW.sweep(SW.Case(controller="passive", duration=1.0),
                              {"added_mass": [0.0, 1e6]}, progress=False), ValueError,
         r"sweep axis 'added_mass': 1e\+06 kg added to the 0 kg the 'nominal' load carries is not "
         r"plausible: .*PAYLOAD_RATING = 1000 kg", "api-sweep-added-mass-1000t"),
    case(lambda tmp: SW.sweep(SW.Case(controller="passive", duration=1.0),
                              {"body.mass": [2395.0, 1e7]}, progress=False), ValueError,
         r"sweep axis 'body\.mass': the value 10000000\.0 is not physical: body\.mass = "
         r"10000000\.0 kg is not plausible", "api-sweep-body-mass-implausible"),
    case(lambda tmp: SW.sweep(SW.Case(controller="passive", duration=1.0, dt=0.05),
                              {"speed": [5.0]}, progress=False), ValueError,
         r"dt = 0\.05 s is too coarse", "api-sweep-dt-coarse"),

    # -- Command line -------------------------------------------------------------------------
    case(run_cli("simulate", "--set", "compartment.mass=1e9"), EXIT,
         r"compartment\.mass = 1000000000\.0 kg is not plausible: it must be in \(0, 10000\] kg "
         r"\(a patient compartment", "cli-simulate-compartment-mass-implausible"),
    case(run_cli("simulate", "--speed-kmh", "inf"), EXIT,
         r"argument --speed-kmh: 'inf' must be a finite positive number",
         "cli-simulate-speed-inf"),
    case(run_cli("simulate", "--speed-kmh", "-5"), EXIT,
         r"argument --speed-kmh: '-5' must be a finite positive number",
         "cli-simulate-speed-negative"),
    case(run_cli("simulate", "--speed-kmh", "fast"), EXIT,
         r"argument --speed-kmh: 'fast' is not a number", "cli-simulate-speed-word"),
    case(run_cli("simulate", "--speed-kmh", "500", "--duration", "1"), EXIT,
         r"speed = 138\.8[0-9]* is out of range; it must be in \(0, 100\] m/s",
         "cli-simulate-speed-above-max"),
    case(run_cli("simulate", "--dt", "0.05", "--duration", "1"), EXIT,
         r"simulate: error: dt = 0\.05 s is too coarse .*--allow-coarse-dt",
         "cli-simulate-dt-coarse"),
    case(run_cli("simulate", "--dt", "0"), EXIT, r"argument --dt: '0' must be a finite positive",
         "cli-simulate-dt-zero"),
    case(run_cli("simulate", "--duration", "-1"), EXIT,
         r"argument --duration: '-1' must be a finite positive number",
         "cli-simulate-duration-negative"),
    case(run_cli("simulate", "--duration", "nan"), EXIT,
         r"argument --duration: 'nan' must be a finite positive number",
         "cli-simulate-duration-nan"),
    case(run_cli("simulate", "--duration", "0.0001"), EXIT,
         r"duration = 0\.0001 s must be at least one sample", "cli-simulate-duration-below-dt"),
    case(run_cli("simulate", "--controller", "skyhook", "--skyhook-gain", "nan"), EXIT,
         r"argument --skyhook-gain: 'nan' must be a finite number >= 0",
         "cli-simulate-skyhook-gain-nan"),
    case(run_cli("simulate", "--controller", "skyhook", "--skyhook-gain", "-3000"), EXIT,
         r"argument --skyhook-gain: '-3000' must be a finite number >= 0",
         "cli-simulate-skyhook-gain-negative"),
    case(run_cli("simulate", "--controller", "mrac", "--mrac-gamma", "inf"), EXIT,
         r"argument --mrac-gamma: 'inf' must be a finite number >= 0",
         "cli-simulate-mrac-gamma-inf"),
    case(run_cli("simulate", "--controller", "mrac", "--mrac-lambda-hz", "0"), EXIT,
         r"argument --mrac-lambda-hz: '0' must be a finite positive number",
         "cli-simulate-mrac-lambda-zero"),
    case(run_cli("simulate", "--road", "{tmp}/missing.csv"), EXIT,
         r"road profile '.*missing\.csv' does not exist", "cli-simulate-road-csv-missing"),
    case(run_cli("simulate", "--road", "{tmp}/road.csv",
                 files={"road.csv": "x,z\n0,0\n1,inf\n"}), EXIT,
         r"road\.csv: line 3, column 2 \('z'\): value 'inf' is not finite",
         "cli-simulate-road-csv-inf"),
    case(run_cli("simulate", "--road", "iso8608:Z"), EXIT,
         r"simulate: error: unknown ISO 8608 road class 'Z'", "cli-simulate-road-iso8608-class"),
    case(run_cli("simulate", "--road", "gravel"), EXIT, r"unknown road 'gravel'",
         "cli-simulate-road-unknown"),
    case(run_cli("simulate", "--road", "iso8608:C:x"), EXIT,
         r"road 'iso8608:C:x': seed 'x' is not an integer", "cli-simulate-road-iso8608-seed"),
    case(run_cli("simulate", "--controller", "pid"), EXIT,
         r"argument --controller: invalid choice: 'pid'", "cli-simulate-controller-unknown"),
    case(run_cli("simulate", "--speeed-kmh", "20"), EXIT,
         r"unrecognized arguments: --speeed-kmh", "cli-simulate-unknown-option"),
    case(run_cli("simulate", "--out", "{tmp}/taken", files={"taken": "a file\n"}), EXIT,
         r"--out .*taken is a file, not a folder", "cli-simulate-out-is-a-file"),
    case(run_cli("simulate", "--model", "nonisolated", "--controller", "skyhook"), EXIT,
         r"--controller skyhook needs the AVI motors", "cli-simulate-nonisolated-skyhook"),
    case(run_cli("simulate", "--config", "nonisolated"), EXIT,
         r"--config nonisolated: the vehicle model is chosen with --model now; use --model "
         r"nonisolated", "cli-simulate-old-config-spelling"),
    case(run_cli("simulate", "--join-at", "20", "--duration", "5"), EXIT,
         r"--join-at", "cli-simulate-join-at-after-ride"),
    case(run_cli("optimize", "--max-iter", "-1", "--out", "{tmp}/opt"), EXIT,
         r"optimize: error: --max-iter -1 must be >= 0", "cli-optimize-max-iter-negative"),
    case(run_cli("optimize", "--max-iter", "ten"), EXIT,
         r"argument --max-iter: invalid int value: 'ten'", "cli-optimize-max-iter-word"),
    case(run_cli("optimize", "--config", "{tmp}/none.toml", "--out", "{tmp}/opt"), EXIT,
         r"config file .*none\.toml does not exist", "cli-optimize-config-missing"),
    case(run_cli("optimize", "--out", "{tmp}/taken", files={"taken": "x\n"}), EXIT,
         r"--out .*taken is a file, not a folder", "cli-optimize-out-is-a-file"),
    case(run_cli("optimize", "--config", "{tmp}/d.toml", "--out", "{tmp}/opt",
                 files={"d.toml": '[optimize]\nmax_iter = "ten"\n'}), EXIT,
         r"\[optimize\] max_iter = 'ten' must be a whole number", "cli-optimize-toml-max_iter"),
    case(run_cli("optimize", "--config", "{tmp}/d.toml", "--out", "{tmp}/opt",
                 files={"d.toml": '[variables."suspension.k_front"]\nlower = -1000.0\n'
                                  'upper = 50000.0\ninitial = 24000.0\n'}), EXIT,
         r"optimize: error: design space: with suspension\.k_front at its lower bound -1000\.0",
         "cli-optimize-toml-k_front-negative-bound"),
    case(read_only(run_cli("optimize", "--out", "{tmp}/opt")), EXIT,
         r"optimize: error: --out .*opt: cannot write into .* \(Permission denied\); give a "
         r"folder you can write to", "cli-optimize-out-read-only"),
    case(read_only(run_cli("simulate", "--out", "{tmp}/ride")), EXIT,
         r"simulate: error: --out .*ride: cannot write into .* \(Permission denied\)",
         "cli-simulate-out-read-only"),
    case(read_only(run_cli("sweep", "--config", "{tmp}/s.toml", "--out", "{tmp}/sw",
                           files={"s.toml": '[sweep]\n' + SWEEP_AXIS})), EXIT,
         r"sweep: error: --out .*sw: cannot write into .* \(Permission denied\)",
         "cli-sweep-out-read-only"),
    case(run_cli("modes", "--out", "{tmp}/taken", files={"taken": "a file\n"}), EXIT,
         r"--out .*taken is a file, not a folder", "cli-modes-out-is-a-file"),
    case(run_cli("reproduce", "--out", "{tmp}/taken", files={"taken": "a file\n"}), EXIT,
         r"--out .*taken is a file, not a folder", "cli-reproduce-out-is-a-file"),
    case(run_cli("modes", "--speed-kmh", "0"), EXIT,
         r"argument --speed-kmh: '0' must be a finite positive number", "cli-modes-speed-zero"),
    case(run_cli("modes", "--load", "heavy"), EXIT, r"argument --load: invalid choice: 'heavy'",
         "cli-modes-load-unknown"),
    case(run_cli("reproduce", "--duration", "inf"), EXIT,
         r"argument --duration: 'inf' must be a finite positive number",
         "cli-reproduce-duration-inf"),
    case(run_cli("sweep", "--config", "{tmp}/none.toml"), EXIT,
         r"sweep: error: config file .*none\.toml does not exist", "cli-sweep-config-missing"),
    case(run_cli("sweep", "--config", "{tmp}/s.toml", "--out", "{tmp}/taken",
                 files={"s.toml": '[sweep]\n' + SWEEP_AXIS, "taken": "a file\n"}), EXIT,
         r"sweep: error: --out .*taken is a file, not a folder", "cli-sweep-out-is-a-file"),
    case(run_cli("sweep", "--config", "{tmp}/s.toml", "--no-progress",
                 files={"s.toml": '[sweep]\nseed = 1.5\n' + SWEEP_AXIS}), EXIT,
         r"\[sweep\] seed = 1\.5 must be a whole number", "cli-sweep-toml-seed"),
    case(run_cli("sensitivity", "--top", "0", "--out", "{tmp}/s"), EXIT,
         r"sensitivity: error: --top 0 must be at least 1", "cli-sensitivity-top-zero"),
    case(run_cli("sensitivity", "--top", "many"), EXIT,
         r"argument --top: invalid int value: 'many'", "cli-sensitivity-top-word"),
    case(run_cli("sensitivity", "--scenario", "watt", "--out", "{tmp}/s"), EXIT,
         r"scenario 'watt': write ROAD@KMH\[/LOAD\]", "cli-sensitivity-scenario-no-speed"),
    case(run_cli("sensitivity", "--scenario", "watt@fast", "--out", "{tmp}/s"), EXIT,
         r"scenario 'watt@fast': write ROAD@KMH", "cli-sensitivity-scenario-speed-word"),
    case(run_cli("sensitivity", "--scenario", "watt@20/heavy", "--out", "{tmp}/s"), EXIT,
         r"scenario 'watt@20/heavy': unknown load 'heavy'", "cli-sensitivity-scenario-load"),
    case(run_cli("sensitivity", "--scenario", "gravel@20", "--out", "{tmp}/s"), EXIT,
         r"unknown scenario road 'gravel'", "cli-sensitivity-scenario-road"),
    case(run_cli("sensitivity", "--scenario", "watt@nan", "--out", "{tmp}/s"), EXIT,
         r"speed_kmh = nan is not finite", "cli-sensitivity-scenario-speed-nan"),
    case(run_cli("sensitivity", "--design", "{tmp}/none.toml", "--out", "{tmp}/s"), EXIT,
         r"design file .*none\.toml does not exist", "cli-sensitivity-design-missing"),
    case(run_cli("sensitivity", "--design", "{tmp}/design.toml", "--out", "{tmp}/s",
                 files={"design.toml": DESIGN_TOML}), EXIT,
         r"design file .*design\.toml lacks the design variable\(s\) air_spring\.damping",
         "cli-sensitivity-design-lacks-variable"),
    case(run_cli("sensitivity", "--design", "{tmp}/design.toml", "--out", "{tmp}/s",
                 files={"design.toml": _full_design(air_spring__volume=0.5)}), EXIT,
         r"design value of 'air_spring\.volume' = 0\.5 is not strictly inside its bounds",
         "cli-sensitivity-design-outside-bounds"),
    case(run_cli("sensitivity", "--design", "{tmp}/design.toml", "--out", "{tmp}/s",
                 files={"design.toml": "[variables\n"}), EXIT,
         r"design file .*design\.toml is not valid TOML", "cli-sensitivity-design-bad-toml"),
    case(run_cli("sensitivity", "--design", "{tmp}/design.json", "--out", "{tmp}/s",
                 files={"design.json": '{"design": {'}), EXIT,
         r"design file .*design\.json is not valid JSON", "cli-sensitivity-design-bad-json"),
    case(run_cli("sensitivity", "--design", "{tmp}/design.toml", "--out", "{tmp}/s",
                 files={"design.toml": _full_design().replace("value = 10.0", 'value = "ten"')}),
         EXIT, r"variable 'air_spring\.damping' has value 'ten'; it must be a number",
         "cli-sensitivity-design-value-string"),
    case(run_cli("sensitivity", "--design", "{tmp}/design.toml", "--out", "{tmp}/s",
                 files={"design.toml": _full_design() + '[variables."suspension.k_middle"]\n'
                                                        'value = 1.0\n'}), EXIT,
         r"unknown design variable 'suspension\.k_middle': neither a tunable of the controller "
         r"'mrac' \(mrac\.lam, .*\) nor a path into ambujax\.Params",
         "cli-sensitivity-design-unknown-variable"),
    case(run_cli("sensitivity", "--out", "{tmp}/taken", files={"taken": "a file\n"}), EXIT,
         r"--out .*taken is a file, not a folder", "cli-sensitivity-out-is-a-file"),
    case(run_cli("sensitivity", "--dt", "0.05", "--out", "{tmp}/s"), EXIT,
         r"dt = 0\.05 s is too coarse", "cli-sensitivity-dt-coarse"),

    # -- TOML: ambujax optimize --config --------------------------------------------------------
    case(opt_toml("[uncertainty]\npayload = [0.0, 1e7]\n"), ValueError,
         r"uncertainty payload = \[0\.0, 10000000\.0\] kg with a person of up to 110 kg joining "
         r"at each of the 2 changes can load the compartment with 1\.0[0-9]*e\+07 kg, above its "
         r"rated payload PAYLOAD_RATING = 1000 kg", "toml-optimize-uncertainty-payload-implausible"),
    case(opt_toml("[uncertainty]\nperson = [60.0, 1e6]\n"), ValueError,
         r"a person of up to 1e\+06 kg .* not plausible", "toml-optimize-uncertainty-person-1000t"),
    case(opt_toml('[optimize]\nmax_iter = "ten"\n'), ValueError,
         r"\[optimize\] max_iter = 'ten' must be a whole number", "toml-optimize-max_iter-string"),
    case(opt_toml("[optimize]\nmax_iter = 2.5\n"), ValueError,
         r"\[optimize\] max_iter = 2\.5 must be a whole number", "toml-optimize-max_iter-float"),
    case(opt_toml("[optimize]\nmax_iter = -1\n"), ValueError,
         r"\[optimize\] max_iter = -1 is out of range", "toml-optimize-max_iter-negative"),
    case(opt_toml("[optimize]\nmax_iter = true\n"), ValueError,
         r"\[optimize\] max_iter = True must be a whole number", "toml-optimize-max_iter-bool"),
    case(opt_toml("[optimize]\ntolerance = nan\n"), ValueError,
         r"\[optimize\] tolerance = nan is not finite", "toml-optimize-tolerance-nan"),
    case(opt_toml("[optimize]\nmemory_size = 0\n"), ValueError,
         r"\[optimize\] memory_size = 0 is out of range", "toml-optimize-memory_size-zero"),
    case(opt_toml("[optimize]\ncheckpoint_every = 0\n"), ValueError,
         r"\[optimize\] checkpoint_every = 0 is out of range; it must be a whole number >= 1",
         "toml-optimize-checkpoint_every-zero"),
    case(opt_toml("[optimize]\npenalty0 = -1\n"), ValueError,
         r"\[optimize\] penalty0 = -1(\.0)? is out of range; it must be > 0",
         "toml-optimize-penalty0-negative"),
    case(opt_toml("[optimize]\ninner = 0\n"), ValueError,
         r"\[optimize\] inner = 0 is out of range", "toml-optimize-inner-zero"),
    case(opt_toml('[optimize]\nmethod = "sgd"\n'), ValueError,
         r"\[optimize\] method = 'sgd' is not one of 'adam', 'lbfgs'",
         "toml-optimize-method-unknown"),
    case(opt_toml("[optimize]\nlr_decay = 1.5\n"), ValueError,
         r"\[optimize\] lr_decay = 1\.5 is out of range", "toml-optimize-lr_decay-above-1"),
    case(opt_toml('[optimize]\ndt = "x"\n'), ValueError,
         r"\[optimize\] dt = 'x' must be a number", "toml-optimize-dt-string"),
    case(opt_toml("[optimize]\nduration = -1.0\n"), ValueError,
         r"\[optimize\] duration = -1\.0 is out of range; it must be > 0 s",
         "toml-optimize-duration-negative"),
    case(opt_toml("[optimize]\nduration = 1.0\ndt = 0.05\n"), ValueError,
         r"dt = 0\.05 s is too coarse", "toml-optimize-dt-coarse"),
    case(opt_toml('[optimize]\nremat = "yes"\n'), ValueError,
         r"\[optimize\] remat = 'yes' must be true or false", "toml-optimize-remat-string"),
    case(opt_toml("[optimize]\npreview_lags = 2.5\n"), ValueError,
         r"\[optimize\] preview_lags = 2\.5 must be a whole number",
         "toml-optimize-preview_lags-float"),
    case(opt_toml("[optimize]\npreview_lags = 100\n"), ValueError,
         r"\[optimize\] preview_lags = 100 is out of range; it must be a whole number from 0 "
         r"to 16", "toml-optimize-preview_lags-too-many"),
    case(opt_toml("[optimize]\nmax_iters = 10\n"), ValueError,
         r"unknown key\(s\) max_iters in \[optimize\]; allowed: checkpoint_every",
         "toml-optimize-unknown-key"),
    case(opt_toml("[optimise]\nmax_iter = 10\n"), ValueError,
         r"unknown key\(s\) optimise in the file", "toml-optimize-unknown-section"),
    case(opt_toml("[optimize\nmax_iter = 10\n"), ValueError,
         r"config file .*design\.toml is not valid TOML", "toml-optimize-bad-syntax"),
    case(opt_toml('[[scenario]]\nroad = "watt"\nspeed_kmh = "fast"\n'), ValueError,
         r"\[\[scenario\]\] #1 speed_kmh = 'fast' must be a number",
         "toml-optimize-scenario-speed-string"),
    case(opt_toml('[[scenario]]\nroad = "watt"\nspeed_kmh = 0\n'), ValueError,
         r"\[\[scenario\]\] #1 speed_kmh = 0(\.0)? is out of range",
         "toml-optimize-scenario-speed-zero"),
    case(opt_toml('[[scenario]]\nroad = "watt"\nspeed_kmh = 20\nload = "heavy"\n'), ValueError,
         r"\[\[scenario\]\] #1 load = 'heavy' is not one of 'nominal', 'table5'",
         "toml-optimize-scenario-load-unknown"),
    case(opt_toml('[[scenario]]\nroad = "watt"\nspeed_kmh = 20\nweight = -1\n'), ValueError,
         r"\[\[scenario\]\] #1 weight = -1(\.0)? is out of range", "toml-optimize-scenario-weight"),
    case(opt_toml('[[scenario]]\nroad = 5\nspeed_kmh = 20\n'), ValueError,
         r"\[\[scenario\]\] #1 road = 5 must be a string", "toml-optimize-scenario-road-number"),
    case(opt_toml('[[scenario]]\nroad = "watt"\n'), ValueError,
         r"\[\[scenario\]\] #1 needs road and speed_kmh", "toml-optimize-scenario-no-speed"),
    case(opt_toml('[[scenario]]\nroad = "gravel"\nspeed_kmh = 20\n'), ValueError,
         r"unknown scenario road 'gravel'", "toml-optimize-scenario-road-unknown"),
    case(opt_toml('[[scenario]]\nroad = "watt"\nspeed_kmh = 20\nlane = 2\n'), ValueError,
         r"unknown key\(s\) lane in \[\[scenario\]\] #1", "toml-optimize-scenario-unknown-key"),
    case(opt_toml('[variables."air_spring.volume"]\nlower = "low"\n'), ValueError,
         r"\[variables\.\"air_spring\.volume\"\] lower = 'low' must be a number",
         "toml-optimize-variable-lower-string"),
    case(opt_toml('[variables."mrac.lam"]\nupper = [1.0, "x", 1.0]\n'), ValueError,
         r"\[variables\.\"mrac\.lam\"\] upper\[1\] = 'x' must be a number",
         "toml-optimize-variable-upper-list-string"),
    case(opt_toml('[variables."suspension.k_front"]\nlower = -1000.0\nupper = 50000.0\n'
                  'initial = 24000.0\n'), ValueError,
         r"suspension\.k_front at its lower bound -1000\.0 .*suspension\.k_front = -1000\.0 is "
         r"out of range", "toml-optimize-variable-k_front-negative-bound"),
    case(opt_toml('[variables."air_spring.volume"]\nlower = 0.0\nscale = "linear"\n'), ValueError,
         r"air_spring\.volume at its lower bound 0\.0 .*air_spring\.volume = 0\.0 is out of range",
         "toml-optimize-variable-volume-lower-zero-linear"),
    case(opt_toml('[variables."air_spring.volume"]\nlower = 0.0\n'), ValueError,
         r"\[variables\.\"air_spring\.volume\"\]: design variable air_spring\.volume: a "
         r"log-scaled variable needs a positive lower bound",
         "toml-optimize-variable-log-lower-zero"),
    case(opt_toml('[variables."air_spring.volume"]\nupper = 0.001\n'), ValueError,
         r"\[variables\.\"air_spring\.volume\"\]: design variable air_spring\.volume: upper "
         r"bound must exceed lower bound", "toml-optimize-variable-upper-below-lower"),
    case(opt_toml('[variables."suspension.k_rear"]\nlower = 50000.0\nupper = 100000.0\n'),
         ValueError, r"new design variable 'suspension\.k_rear' needs initial",
         "toml-optimize-variable-new-without-initial"),
    case(opt_toml('[variables."suspension.k_middle"]\nlower = 1.0\nupper = 2.0\ninitial = 1.5\n'),
         ValueError, r"unknown design variable 'suspension\.k_middle'",
         "toml-optimize-variable-unknown"),
    case(opt_toml('[variables]\n"air_spring.volume" = 0.01\n'), ValueError,
         r"\[variables\] air_spring\.volume must be a table of initial, lower, scale",
         "toml-optimize-variable-not-a-table"),
    case(opt_toml('[variables."air_spring.volume"]\ninitial = 0.05\n'), ValueError,
         r"\[variables\.\"air_spring\.volume\"\]: design variable air_spring\.volume: initial "
         r"value 0\.05 must lie strictly inside", "toml-optimize-variable-initial-outside"),
    case(opt_toml('[variables."mrac.lam"]\nlower = [1.0, 2.0]\n'), ValueError,
         r"\[variables\.\"mrac\.lam\"\]: .*lower.*shape \(2,\)",
         "toml-optimize-variable-lower-shape"),
    case(opt_toml('[variables."air_spring.volume"]\nscale = 3\n'), ValueError,
         r"\[variables\.\"air_spring\.volume\"\] scale = 3 must be a string",
         "toml-optimize-variable-scale-number"),
    case(opt_toml('[variables."air_spring.volume"]\nmaximum = 0.03\n'), ValueError,
         r"unknown key\(s\) maximum in \[variables\.\"air_spring\.volume\"\]",
         "toml-optimize-variable-unknown-key"),

    # -- TOML: ambujax sweep --config -----------------------------------------------------------
    case(sweep_toml("seed = 1.5"), ValueError, r"\[sweep\] seed = 1\.5 must be a whole number",
         "toml-sweep-seed-float"),
    case(sweep_toml("seed = -1"), ValueError, r"\[sweep\] seed = -1 is out of range",
         "toml-sweep-seed-negative"),
    case(sweep_toml('method = "lhs"\nsamples = 0',
                    axis='[[sweep.axis]]\nname = "speed"\nlower = 5.0\nupper = 10.0\n'),
         ValueError, r"\[sweep\] samples = 0 is out of range", "toml-sweep-samples-zero"),
    case(sweep_toml('dt = "x"'), ValueError, r"\[sweep\] dt = 'x' must be a number",
         "toml-sweep-dt-string"),
    case(sweep_toml("dt = 0.05"), ValueError, r"dt = 0\.05 s is too coarse",
         "toml-sweep-dt-coarse"),
    case(sweep_toml("duration = 0"), ValueError, r"\[sweep\] duration = 0(\.0)? is out of range",
         "toml-sweep-duration-zero",
         marks=()),
    case(sweep_toml('speed_kmh = "fast"'), ValueError,
         r"\[sweep\] speed_kmh = 'fast' must be a number", "toml-sweep-speed_kmh-string"),
    case(sweep_toml('controller = "skyhook"\ndesign = {"skyhook.gain" = -1}'), ValueError,
         r"Skyhook\.gain = -1(\.0)? is out of range", "toml-sweep-skyhook-gain-negative"),
    case(sweep_toml('controller = "pid"'), ValueError,
         r"\[sweep\] controller = 'pid' is not one of 'passive'", "toml-sweep-controller-unknown"),
    case(sweep_toml('method = "random"'), ValueError,
         r"\[sweep\] method = 'random' is not one of 'grid', 'lhs'", "toml-sweep-method-unknown"),
    case(sweep_toml("chunk_size = 0"), ValueError, r"\[sweep\] chunk_size = 0 is out of range",
         "toml-sweep-chunk_size-zero"),
    case(sweep_toml('load = "heavy"'), ValueError, r"load 'heavy' is unknown",
         "toml-sweep-load-unknown"),
    case(sweep_toml('design = "design.toml"', files={"design.toml": DESIGN_TOML}), ValueError,
         r"design file .*design\.toml lacks the design variable\(s\) air_spring\.damping",
         "toml-sweep-design-lacks-variable"),
    case(sweep_toml("road = 5"), ValueError, r"\[sweep\] road = 5 must be a road spec string",
         "toml-sweep-road-number"),
    case(sweep_toml('road = "iso8608:Z"'), ValueError, r"unknown ISO 8608 road class 'Z'",
         "toml-sweep-road-iso8608-class"),
    case(sweep_toml('metrics = "a_w"'), ValueError,
         r"\[sweep\] metrics must be a list of output names", "toml-sweep-metrics-not-a-list"),
    case(sweep_toml("samples = 4"), ValueError, r"samples is for method='lhs'",
         "toml-sweep-samples-on-grid"),
    case(sweep_toml('design = "nowhere.toml"'), ValueError,
         r"design file .*nowhere\.toml does not exist", "toml-sweep-design-missing"),
    case(sweep_toml('method = "lhs"\nsamples = 4\nheatmaps = ["a_w"]',
                    axis='[[sweep.axis]]\nname = "speed"\nlower = 5.0\nupper = 10.0\n'
                         '[[sweep.axis]]\nname = "air_spring.damping"\nlower = 10.0\n'
                         'upper = 100.0\n'),
         ValueError, r"\[sweep\] heatmaps = \['a_w'\] needs a grid over exactly two axes; this "
                     r"sweep is method = 'lhs'", "toml-sweep-heatmaps-on-lhs"),
    case(sweep_toml('metrics = ["comfort"]'), ValueError,
         r"\[sweep\] metrics: unknown output\(s\) comfort", "toml-sweep-metrics-unknown"),
    case(sweep_toml("speeds = [1]"), ValueError, r"unknown key\(s\) speeds in \[sweep\]",
         "toml-sweep-unknown-key"),
    case(sweep_toml(axis='[[sweep.axis]]\nname = "speed"\nvalues = "abc"\n'), ValueError,
         r"\[\[sweep\.axis\]\] #1 \(speed\): values = 'abc' must be a non-empty list",
         "toml-sweep-axis-values-string"),
    case(sweep_toml(axis='[[sweep.axis]]\nname = "speed"\nvalues = [5.0, "abc"]\n'), ValueError,
         r"\[\[sweep\.axis\]\] #1 \(speed\) values\[1\] = 'abc' must be a number",
         "toml-sweep-axis-value-string"),
    case(sweep_toml(axis='[[sweep.axis]]\nname = "suspension.k_middle"\nvalues = [1.0]\n'),
         ValueError, r"unknown sweep axis 'suspension\.k_middle'", "toml-sweep-axis-name-unknown"),
    case(sweep_toml(axis='[[sweep.axis]]\nname = "air_spring.volume"\nvalues = [0.007, -1.0]\n'),
         ValueError, rf"sweep axis 'air_spring\.volume': the value {NP}-1\.0\)? is not physical: "
                     r"air_spring\.volume = -1\.0 is out of range",
         "toml-sweep-axis-volume-negative"),
    case(sweep_toml(axis='[[sweep.axis]]\nname = "air_spring.gamma"\nlower = 1.0\nupper = 2.0\n'
                         'num = 3\n'),
         ValueError, rf"sweep axis 'air_spring\.gamma': the value {NP}2\.0\)? is not physical: "
         r"air_spring\.gamma = 2\.0 is out of range; it must be in \[1, 1\.67\]",
         "toml-sweep-axis-gamma-above-range"),
    case(sweep_toml(axis='[[sweep.axis]]\nname = "speed"\nvalues = [0.0, 5.0]\n'), ValueError,
         r"speed = \[0\. 5\.\] is out of range", "toml-sweep-axis-speed-zero"),
    case(sweep_toml(axis='[[sweep.axis]]\nname = "added_mass"\nvalues = [-10.0]\n'), ValueError,
         r"sweep axis 'added_mass': values \[-10\.0\] are not physical; they must be >= 0 kg",
         "toml-sweep-axis-added_mass-negative"),
    case(sweep_toml('controller = "skyhook"',
                    axis='[[sweep.axis]]\nname = "skyhook.gain"\nvalues = [-1.0]\n'), ValueError,
         r"sweep axis 'skyhook\.gain': values \[-1\.0\] are not physical; they must be >= 0",
         "toml-sweep-axis-skyhook-gain-negative"),
    case(sweep_toml('controller = "mrac"', axis='[[sweep.axis]]\nname = "mrac.lam"\n'
                                                'values = [0.0, 3.0]\n'), ValueError,
         r"sweep axis 'mrac\.lam': values \[0\.0, 3\.0\] are not physical; they must be > 0",
         "toml-sweep-axis-mrac-lam-zero"),
    case(sweep_toml('controller = "mrac"', axis='[[sweep.axis]]\nname = "mrac.lam[5]"\n'
                                                'values = [3.0]\n'), ValueError,
         r"sweep axis 'mrac\.lam\[5\]': index \[5\] does not fit the variable's shape \(3,\)",
         "toml-sweep-axis-index-out-of-range"),
    case(sweep_toml(axis='[[sweep.axis]]\nname = 5\nvalues = [3.0]\n'), ValueError,
         r"\[\[sweep\.axis\]\] #1: name = 5 must be a string", "toml-sweep-axis-name-number"),
    case(sweep_toml(axis='[[sweep.axis]]\nname = "mrac.gamma_x"\nvalues = [1e6]\n'), ValueError,
         r"sweep axis 'mrac\.gamma_x': 'mrac\.gamma_x' is a tunable of the controller 'mrac', "
         r"but the controller here is 'passive'; select 'mrac'",
         "toml-sweep-axis-mrac-on-passive"),
    case(sweep_toml(axis='[[sweep.axis]]\nname = "speed"\nlower = 5.0\nupper = 10.0\n'
                         'num = 0\n'),
         ValueError, r"\[\[sweep\.axis\]\] #1 \(speed\) num = 0 is out of range",
         "toml-sweep-axis-num-zero"),
    case(sweep_toml(axis='[[sweep.axis]]\nname = "speed"\nlower = 10.0\nupper = 5.0\nnum = 2\n'),
         ValueError, r"axis 'speed': upper = 5\.0 must exceed lower = 10\.0",
         "toml-sweep-axis-upper-below-lower"),
    case(sweep_toml(axis='[[sweep.axis]]\nname = "speed"\nvalues = [5.0]\nstep = 1\n'),
         ValueError, r"unknown key\(s\) step in \[\[sweep\.axis\]\] #1",
         "toml-sweep-axis-unknown-key"),
    case(sweep_toml('method = "lhs"\nsamples = 4'), ValueError,
         r"axis 'air_spring\.damping': a Latin hypercube needs lower and upper",
         "toml-sweep-lhs-values-axis"),
    case(sweep_toml(axis=""), ValueError, r"give at least one \[\[sweep\.axis\]\]",
         "toml-sweep-no-axis"),
]


# ----------------------------------------------------------------------------------------------
# The tests


class ReachedHeavyComputation(AssertionError):
    """A bad input got as far as the simulator or the sweep's chunk function."""


def _tripwire(what):
    def reached(*args, **kwargs):
        raise ReachedHeavyComputation(f"the bad input reached {what} instead of being refused "
                                      "before it")
    return reached


@contextlib.contextmanager
def _nothing_heavy(monkeypatch):
    """Fail if the simulator or the sweep's chunk function is traced or even called inside."""
    traces = (S.traces(), SW.chunk_traces())
    with monkeypatch.context() as m:
        m.setattr(S, "_simulate", _tripwire("the simulator (ambujax.simulation._simulate)"))
        m.setattr(SWR, "_chunk", _tripwire("the sweep's chunk function (ambujax.analysis.sweep.run._chunk)"))
        yield
    after = (S.traces(), SW.chunk_traces())
    assert after == traces, ("the simulator or the sweep's chunk function was traced: "
                             f"(traces, chunk traces) went from {traces} to {after}")


@pytest.mark.parametrize("call, expected, pattern", CASES)
def test_bad_input_is_refused_early(call, expected, pattern, tmp_path, monkeypatch):
    with _nothing_heavy(monkeypatch):
        if expected == EXIT:
            code, err = call(tmp_path)
            assert code == cli.EXIT_BAD_INPUT, f"exit code {code!r}, stderr: {err!r}"
            message = err
        else:
            with pytest.raises(Exception) as info:
                call(tmp_path)
            assert type(info.value) is expected, (
                f"raised {type(info.value).__name__}, not {expected.__name__}: {info.value}")
            message = str(info.value)
    assert re.search(pattern, message, flags=re.DOTALL), (
        f"the message does not match {pattern!r}:\n{message}")


def _entry_point(case_id: str) -> str:
    return "-".join(case_id.split("-")[:2])


FLOORS = {"api-params": 22, "api-simulate": 30, "api-loadchange": 10, "api-noise": 4,
          "api-skyhook": 5, "api-mrac": 9, "api-pole": 3, "api-lqr": 6, "api-comfort": 7,
          "api-road": 20, "api-alsettings": 7, "api-design": 29, "api-sweep": 16,
          "cli-simulate": 23, "cli-optimize": 6, "cli-modes": 3, "cli-reproduce": 2,
          "cli-sensitivity": 16, "cli-sweep": 3, "toml-optimize": 41, "toml-sweep": 37}
"""Cases per entry point, at the table's present size: removing a case means lowering its
floor here, on purpose."""


def test_the_table_covers_every_entry_point():
    ids = [p.id for p in CASES]
    assert len(set(ids)) == len(ids), "case ids must be unique"
    counts = collections.Counter(_entry_point(i) for i in ids)
    kinds = collections.Counter(i.split("-")[0] for i in ids)
    gaps = sum(1 for p in CASES if p.marks)
    assert len(ids) >= 70 and len(ids) - gaps >= 60, (len(ids), gaps)
    assert kinds["api"] >= 150 and kinds["cli"] >= 50 and kinds["toml"] >= 75, kinds
    assert set(counts) == set(FLOORS), set(counts) ^ set(FLOORS)
    short = {e: (counts[e], least) for e, least in FLOORS.items() if counts[e] < least}
    assert not short, f"entry points with fewer cases than their floor: {short}"
    for p in CASES:  # every case has its pattern, and only gaps are marked
        assert isinstance(p.values[2], str) and re.compile(p.values[2]), p.id
        assert all(m.name == "xfail" and m.kwargs["strict"] and m.kwargs["reason"].startswith(
            "GAP: ") for m in p.marks), p.id


def test_the_guard_catches_what_gets_through(monkeypatch):
    """The guard of the table's test can fail: a good ride reaches the simulator's tripwire, a
    good sweep the chunk function's, and a trace of either (its counter growing) is caught."""
    with pytest.raises(ReachedHeavyComputation, match="the simulator"):
        with _nothing_heavy(monkeypatch):
            sim()(None)
    with pytest.raises(ReachedHeavyComputation, match="chunk function"):
        with _nothing_heavy(monkeypatch):
            SW.sweep(SW.Case(controller="passive", duration=1.0), {"speed": [5.0]},
                     chunk_size=1, progress=False)
    for counter, module in (("traces", S), ("chunk_traces", SW)):
        real = getattr(module, counter)
        with monkeypatch.context() as m:
            with pytest.raises(AssertionError, match="was traced"):
                with _nothing_heavy(monkeypatch):
                    m.setattr(module, counter, lambda real=real: real() + 1)
