"""Baseline + MRAC augmentation: the baseline exactly, matching, Lyapunov decrease, adaptation."""

import jax.numpy as jnp
import numpy as np
import pytest

import ambujax as aj
from ambujax.controllers import design_model
from ambujax.controllers.augmented import AugmentedMRAC
from ambujax.controllers.mrac import lyapunov_function
from ambujax.controllers.output_feedback import OutputFeedback, default_gain

NOMINAL = aj.Params()
TABLE5 = aj.table5()
HUMP = aj.WattHump(start=1.0)


def _baseline_gain():
    """A baseline with every block in use: skyhook, a stroke spring and cross-mount terms."""
    k = default_gain()
    k[:, 0:4] += 2000.0 * np.eye(4)        # a spring in parallel with the air spring (N/m)
    k[:, 4:8] += 300.0 * np.eye(4)         # and a damper (N s/m)
    k[2, 9] = 500.0                        # the rear-left motor reads the front-right mount
    k[3, 12:16] = -200.0                   # the rear-right motor reads the body's velocity
    return k


def _aug(gamma=1e6, **kw):
    return AugmentedMRAC.from_params(NOMINAL, gain=_baseline_gain(), gamma_x=gamma,
                                     gamma_r=gamma, gamma_theta=gamma, **kw)


@pytest.mark.slow  # one of the suite's heaviest (pytest -m slow runs it)
def test_without_adaptation_it_is_the_baseline_bit_for_bit():
    ctrl = _aug(0.0)
    a = aj.simulate(TABLE5, HUMP, ctrl, duration=3.0)
    b = aj.simulate(TABLE5, HUMP, OutputFeedback(_baseline_gain()), duration=3.0)
    np.testing.assert_array_equal(np.asarray(a.force_cmd), np.asarray(b.force_cmd))


def test_matching_gains_make_the_true_plant_the_reference_model():
    """Table 5 compartment, baseline included: A + B (K_bxᵀ + K_x*ᵀ) = A_r, and the inputs
    ``E v_b + B (K_brᵀ + K_r*ᵀ) r`` equal the reference model's ``E_r v_b + B_m r``; the nominal
    compartment's matching gains are zero (the baseline alone)."""
    ctrl = _aug()
    true = design_model(TABLE5)
    kx, kr, _ = ctrl.ideal_gains(true)
    kbx, kbr = ctrl.baseline_gains()
    a, b, e = true.state_space()
    a_r, e_r, b_m = ctrl.reference_matrices()
    scale = np.abs(np.asarray(a_r)).max()
    np.testing.assert_allclose(a + b @ (kbx.T + kx.T), a_r, atol=1e-12 * scale)
    inputs = jnp.concatenate([e, jnp.zeros((6, 3))], axis=1) + b @ (kbr.T + kr.T)
    np.testing.assert_allclose(inputs, jnp.concatenate([e_r, jnp.zeros((6, 3))], axis=1) + b_m,
                               atol=1e-12 * scale)
    kx0, kr0, _ = ctrl.ideal_gains(ctrl.design)
    assert np.abs(np.asarray(kx0)).max() < 1e-9 * np.abs(np.asarray(kx)).max()
    assert np.abs(np.asarray(kr0)).max() < 1e-9 * np.abs(np.asarray(kr)).max()


def test_the_reference_model_is_the_nominal_closed_loop_under_the_baseline():
    """Without adaptation, the nominal compartment follows the reference model to within 1 % of
    each axis' peak over a Watt hump (measured 0.2–0.6 %: the sample hold and the air springs'
    nonlinearity), the Table 5 compartment departs from it by 2 % or more on every axis
    (measured 2–30 %): the reference model is the baseline's loop with the nominal load."""
    def error(params):
        st = aj.simulate(params, HUMP, _aug(0.0), duration=4.0, saturation=False).controller_state
        return np.abs(np.asarray(st.error)).max(0) / np.abs(np.asarray(st.x)).max(0)

    assert np.all(error(NOMINAL) <= 0.01), error(NOMINAL)
    assert np.all(error(TABLE5) >= 0.02), error(TABLE5)


def test_lyapunov_function_non_increasing_in_the_matched_case():
    """Table 5 plant, estimates from zero, no saturation and no noise: V never grows by more
    than the sampled-data discretization allows (measured: 7.7e-8 V(0)), falls over the ride,
    and the tracking error dies out (0.65 % of its peak in the last second)."""
    ctrl = _aug(1e6)
    tr = aj.simulate(TABLE5, HUMP, ctrl, duration=10.0, saturation=False)
    assert int(tr.status) == 0
    v = np.asarray(lyapunov_function(ctrl, tr.controller_state, design_model(TABLE5)))
    assert np.diff(v).max() <= 1e-6 * v[0], np.diff(v).max() / v[0]
    assert v[-1] < v[0]
    e = np.asarray(tr.controller_state.error)
    p = np.asarray(ctrl.lyapunov_p())
    en = np.sqrt(np.einsum("ti,ij,tj->t", e, p, e))
    assert en[-1000:].max() <= 0.01 * en.max()


def test_the_augmentation_carries_a_passenger_who_joins_during_the_ride():
    """78 kg join at t = 2 s (Table 5) on a flat road: the adaptive bias takes up the weight and
    the strokes return to zero (measured 0.5 mm in the last second, Γ = 1e7; 2.3 mm at 3e6)
    and the motors carry the weight; without adaptation the compartment keeps the 34 mm sag
    that the air springs and the baseline's stroke spring allow."""
    change = aj.LoadChange.table5(2.0)
    flat = aj.Step(height=0.0)
    adapted = aj.simulate(NOMINAL, flat, _aug(1e7), duration=12.0, load_change=change)
    fixed = aj.simulate(NOMINAL, flat, _aug(0.0), duration=12.0, load_change=change)
    assert int(adapted.status) == 0
    sag_adapted = float(jnp.max(jnp.abs(adapted.stroke[-1000:])))
    sag_fixed = float(jnp.max(jnp.abs(fixed.stroke[-1000:])))
    assert sag_adapted < 1e-3 < 0.02 < sag_fixed
    assert float(jnp.sum(adapted.force[-1])) == pytest.approx(78 * 9.81, rel=1e-2)


@pytest.mark.parametrize("kw, match", [
    (dict(gain=np.zeros((4, 15))), r"\(4, 16\)"),
    (dict(k_ff=np.zeros((3, 7))), r"k_ff has shape"),
    (dict(gamma_x=-1.0), r"gamma_x"),
    (dict(gain="skyhook"), r"gain = 'skyhook'"),
])
def test_bad_settings_are_refused_naming_them(kw, match):
    with pytest.raises(ValueError, match=match):
        AugmentedMRAC.from_params(NOMINAL, **kw)


def test_an_unstable_baseline_is_refused_with_the_fix():
    """A negative stroke spring stronger than the air springs makes the nominal closed loop
    (the reference model) unstable."""
    k = default_gain()
    k[:, 0:4] = -4e4 * np.eye(4)
    with pytest.raises(ValueError, match=r"unstable.*default_gain"):
        AugmentedMRAC.from_params(NOMINAL, gain=k)
