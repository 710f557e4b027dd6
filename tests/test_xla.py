"""ambujax's XLA compiler options (`ambujax._xla`): where they apply, what happens to an option
the installed XLA does not know, and that they change no result."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ambujax
from ambujax import _xla
from ambujax import params as P
from ambujax import road as R
from ambujax import simulation as S
from ambujax.controllers import MRAC


def test_unknown_option_is_left_out(monkeypatch):
    """An option this XLA does not have (an older or newer jaxlib) is dropped, so programs
    still compile; the known ones are kept."""
    monkeypatch.setitem(_xla.COMPILER_OPTIONS, "xla_no_such_option_in_any_xla", True)
    opts = _xla.compiler_options()
    assert "xla_no_such_option_in_any_xla" not in opts
    # Every other option is kept exactly where this XLA knows it (jaxlib 0.10 knows them all).
    for name, value in _xla.COMPILER_OPTIONS.items():
        if name != "xla_no_such_option_in_any_xla":
            assert (opts.get(name, "absent") == value) == _xla._known(name, value), name
    assert ambujax.compiler_options() == opts
    f = _xla.jit(lambda x: 2.0 * x)
    assert float(f(jnp.asarray(3.0))) == 6.0


def test_options_reach_the_outermost_compile_only():
    """A function compiled by `_xla.jit` passes its options to XLA when called at the top level
    (a misspelt option given explicitly is XLA's error, not silently dropped), also ahead of
    time; called inside another jit or a transformation, it is inlined, as JAX requires, and
    runs with the outer program's options."""
    f = _xla.jit(lambda x: jnp.sin(x) * x, options={"xla_misspelt_option": 1})
    with pytest.raises(Exception, match="No such compile option"):
        f(jnp.asarray(0.5))
    with pytest.raises(Exception, match="No such compile option"):
        f.lower(jnp.asarray(0.5)).compile()
    x = jnp.asarray(0.5)
    want = float(jnp.sin(x) * x)
    assert float(jax.jit(lambda y: f(y))(x)) == pytest.approx(want, rel=1e-15)
    np.testing.assert_allclose(jax.vmap(f)(jnp.array([0.5, 0.25])),
                               jnp.sin(jnp.array([0.5, 0.25])) * jnp.array([0.5, 0.25]),
                               rtol=1e-15)
    assert float(jax.grad(f)(x)) == pytest.approx(float(jnp.cos(x) * x + jnp.sin(x)),
                                                  rel=1e-14)


def test_options_change_no_ride():
    """The MRAC ride compiled with ambujax's options (a top-level `simulate`) and compiled
    without them (inlined into a plain `jax.jit`) agree to rounding."""
    p = P.Params()
    ctl = MRAC.from_params(p)
    road = R.WattHump(start=0.1)

    def ride(q):
        tr = S.simulate(q, road, ctl, speed=20 / 3.6, duration=2.0)
        return tr.pelvis_acc, tr.force, S.ride_metrics(tr)["a_w"]

    with_opts = ride(p)
    plain = jax.jit(ride)(p)
    scale = float(jnp.max(jnp.abs(with_opts[0])))
    assert float(jnp.max(jnp.abs(with_opts[0] - plain[0]))) <= 1e-11 * scale
    assert float(jnp.max(jnp.abs(with_opts[1] - plain[1]))) <= 1e-11 * float(
        jnp.max(jnp.abs(with_opts[1])))
    assert float(with_opts[2]) == pytest.approx(float(plain[2]), rel=1e-12)
    assert float(with_opts[2]) > 0.0
