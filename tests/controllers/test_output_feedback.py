"""Static output feedback (`ambujax.OutputFeedback`, registered as ``sof``): each column block
of its gain against the physical element it reproduces, and its refusals. Its gradient under
jit and vmap is covered with every registered controller by test_registry.py."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import ambujax as aj
from ambujax import params as P
from ambujax.controllers import output_feedback as OF

SPEED = 20 / 3.6
ROAD = aj.WattHump(start=0.5)


def _ride(params, ctrl, dt):
    return aj.simulate(params, ROAD, ctrl, speed=SPEED, duration=2.0, dt=dt)


def _rel(a, b):
    return float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(b)))


def test_default_gain_is_the_skyhook():
    """The default gain (the optimizer's start) is the default skyhook, bit for bit: the
    compartment-velocity block is the skyhook's, and the column order is the mounts'."""
    p = P.Params()
    a = _ride(p, aj.OutputFeedback(OF.default_gain()), 1e-3)
    b = _ride(p, aj.Skyhook(OF.DEFAULT_SKYHOOK), 1e-3)
    np.testing.assert_array_equal(np.asarray(a.force_cmd), np.asarray(b.force_cmd))
    np.testing.assert_array_equal(np.asarray(a.pelvis_acc), np.asarray(b.pelvis_acc))


def _converges(params_extra, gain, what):
    """The sampled feedback `gain` converges to the continuous element of `params_extra` (a
    passive ride) as dt shrinks: first order, and small at 1 kHz."""
    errs = []
    for dt in (1e-3, 5e-4):
        fb = _ride(P.Params(), aj.OutputFeedback(gain), dt)
        ref = _ride(params_extra, aj.Passive(), dt)
        assert int(fb.status) == 0 and int(ref.status) == 0
        errs.append(_rel(fb.pelvis_acc, ref.pelvis_acc))
    assert errs[0] < 0.02, (what, errs)
    assert 1.6 < errs[0] / errs[1] < 2.5, (what, errs)  # halving dt halves the error


@pytest.mark.slow  # one of the suite's heaviest (pytest -m slow runs it)
def test_stroke_rate_block_is_a_damper_in_parallel():
    c = 800.0  # N s/m per unit, on the diagonal of the stroke-rate block
    gain = np.zeros((4, 16))
    gain[:, 4:8] = c * np.eye(4)
    base = P.Params()
    extra = eqx.tree_at(lambda q: q.air_spring.damping, base, base.air_spring.damping + c)
    _converges(extra, gain, "damper")


@pytest.mark.slow  # one of the suite's heaviest (pytest -m slow runs it)
def test_stroke_block_is_a_stiffer_air_spring():
    """A negative stroke gain K_a,i (V0/V0' − 1) per mount is the air spring of volume V0' > V0
    (K_a = γ F_s A_c / V0): softer."""
    base = P.Params()
    v1 = 1.5 * base.air_spring.volume
    k_air = np.asarray(P.air_spring_stiffness(base))
    gain = np.zeros((4, 16))
    gain[:, 0:4] = np.diag(k_air * (float(base.air_spring.volume / v1) - 1.0))
    extra = eqx.tree_at(lambda q: q.air_spring.volume, base, v1)
    _converges(extra, gain, "air spring")


def test_off_diagonal_gains_route_a_front_reading_to_a_rear_motor():
    """Rows are motors and columns readings: the rear-left motor fed the front-left stroke and
    the rear-right motor the front-right stroke rate command exactly ``−K y`` of the readings
    the trajectory records (the front mounts meet the hump one wheelbase before the rear)."""
    gain = np.zeros((4, 16))
    gain[2, 0] = 3e4     # RL motor <- FL stroke (N/m)
    gain[3, 5] = 1500.0  # RR motor <- FR stroke rate (N s/m)
    tr = _ride(P.Params(), aj.OutputFeedback(gain), 1e-3)
    f = np.asarray(tr.force_cmd)
    np.testing.assert_allclose(f[:, 2], -3e4 * np.asarray(tr.stroke[:, 0]), rtol=1e-12,
                               atol=1e-12)
    np.testing.assert_allclose(f[:, 3], -1500.0 * np.asarray(tr.stroke_rate[:, 1]), rtol=1e-12,
                               atol=1e-12)
    np.testing.assert_array_equal(f[:, :2], 0.0)  # the front motors have no gain
    assert np.max(np.abs(f[:, 2])) > 10.0


def test_bad_gains_are_refused_naming_the_shape():
    with pytest.raises(ValueError, match=r"OutputFeedback.gain has shape \(4, 4\); it must be "
                                         r"\(4, 16\)"):
        aj.OutputFeedback(np.zeros((4, 4)))
    bad = np.zeros((4, 16))
    bad[1, 3] = np.nan
    with pytest.raises(ValueError, match=r"OutputFeedback.gain\[1, 3\] = nan is not finite"):
        aj.OutputFeedback(bad)
    with pytest.raises(ValueError, match=r"must be a \(4, 16\) array of numbers"):
        aj.OutputFeedback("stiff")


def test_registered_with_units_per_column_block():
    spec = aj.controllers.get("sof")
    t = spec.tunable("gain")
    units = t.units((4, 16))
    assert units[:4] == ["N/m"] * 4 and units[4:16] == ["N s/m"] * 12
    assert units[16:20] == ["N/m"] * 4  # the next row starts with the stroke block again
    space = aj.design.design_space(controller="sof")
    assert [v.name for v in space.variables] == ["air_spring.volume", "air_spring.damping",
                                                 "sof.gain"]
