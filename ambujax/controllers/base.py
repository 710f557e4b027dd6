"""The controller interface.

A controller is a PyTree (an `equinox.Module`) whose fields are its gains and settings — dynamic,
so they can be swept and differentiated. It is used through two pure functions:

* ``init(self, dt) -> state``: the controller's initial internal state (any PyTree; ``()`` if
  none) for the sample interval `dt` (s) — the place to precompute anything that depends on
  `dt` (e.g. an exactly discretized reference model), so that `step` does not redo it;
* ``step(self, state, meas, dt) -> (force, state)``: one sample. `meas` is a
  `ambujax.sensors.Measurement`, `dt` the sample interval (s); `force` is the (4,) array of
  commanded motor forces (N), FL, FR, RL, RR, positive pushing the compartment up.

``record(self, state)`` (optional) says what of the state the trajectory keeps at each sample.
``front_end(self, state)`` (optional) declares the linear part of the controller (`FrontEnd`):
the simulator then folds it into the plant's step matrix and calls ``step_front`` instead of
``step`` (the two must agree; `Controller.step_via_front_end` writes ``step`` from the other).
``chassis_sensors`` (a class attribute, default False) asks the simulator for the chassis
sensors too (`ambujax.sensors`); ``check_ride(self, params, speed)`` (optional) is called on
concrete values before a ride, for checks of the controller's own.

The simulator applies the motors' smooth saturation to the commanded force and holds it over the
sample interval (zero-order hold). Internal states are recorded in the trajectory.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax
import jax.numpy as jnp


class Controller(eqx.Module):
    """Abstract base of all controllers."""

    @abc.abstractmethod
    def init(self, dt):
        """Initial controller state (a PyTree) for sample interval `dt` (s)."""

    @abc.abstractmethod
    def step(self, state, meas, dt):
        """Return ``(force (4,), new_state)`` for measurement `meas` (see module docstring)."""

    def record(self, state):
        """What the trajectory keeps of `state` at every sample (default: all of it). Override
        to leave out constants, so that they are not stored once per sample."""
        return state

    def front_end(self, state) -> "FrontEnd | None":
        """The controller's linear front end for its initial `state` (from `init`), or None
        (the default: the simulator calls `step` with a `Measurement`)."""
        return None

    def step_front(self, state, out, dt):
        """One sample of a controller with a `FrontEnd`, given the front end's outputs `out`
        (n_o,) at this sample: ``(force (4,), new_state)``. The linear state in `state` is left
        as it came (the simulator steps it); `with_linear_state` puts it back for the record."""
        raise NotImplementedError(f"{type(self).__name__} declares no front end")

    def linear_state(self, state):
        """The (n_s,) linear state of the front end held in `state` (empty by default)."""
        return jnp.zeros((0,))

    def with_linear_state(self, state, s):
        """`state` with the front end's linear state `s` (n_s,) put in (default: unchanged)."""
        return state

    def step_via_front_end(self, state, meas, dt):
        """`step` written from the front end: the one definition of what a controller with a
        `FrontEnd` computes, whether the simulator folds its front end or not."""
        from ..sensors import mount_readings

        from .design_model import _matvec  # multiply-and-sums: they fuse, where dots do not

        fe = self.front_end(state)
        f = _matvec(fe.readout, mount_readings(meas))
        s = self.linear_state(state)
        out = _matvec(fe.out_s, s) + _matvec(fe.out_f, f) + fe.out_c
        force, new = self.step_front(state, out, dt)
        return force, self.with_linear_state(new, _matvec(fe.a, s) + _matvec(fe.b, f))


class FrontEnd(eqx.Module):
    """The linear part of a controller, which the simulator folds into the plant's exact step.

    Many controllers first take fixed linear combinations of the readings (a modal transform, a
    static gain) and run linear filters on them (a reference model, a bank of lags) before
    anything nonlinear happens. Written as

        f_k = R y_k,    s_{k+1} = A s_k + B f_k,    o_k = O_s s_k + O_f f_k + c,

    with ``y_k`` the 24 mount readings (`ambujax.sensors`), ``s`` the controller's linear state
    and ``o_k`` what its nonlinear part (`Controller.step_front`) reads, all of it is one linear
    map of the plant's state, the held force and the road: the simulator stacks it under the
    plant's step matrix, so the loop computes the next plant state, the next features and the
    next outputs in one product, and the controller's step is left with its nonlinear part.
    """

    readout: jax.Array
    """(n_f, 24) R: features from the mount readings."""
    a: jax.Array
    """(n_s, n_s) A: the linear state's update from itself."""
    b: jax.Array
    """(n_s, n_f) B: ... from the features."""
    out_s: jax.Array
    """(n_o, n_s) O_s: the outputs from the linear state."""
    out_f: jax.Array
    """(n_o, n_f) O_f: ... from the features."""
    out_c: jax.Array
    """(n_o,) c: constant outputs."""

    @classmethod
    def static(cls, readout):
        """The front end of a static feedback of the readings, ``u = R y``: no linear state,
        the features are the outputs (the controller's `step_front` returns them)."""
        readout = jnp.asarray(readout)
        n, dtype = readout.shape[0], readout.dtype
        return cls(readout=readout, a=jnp.zeros((0, 0), dtype), b=jnp.zeros((0, n), dtype),
                   out_s=jnp.zeros((n, 0), dtype), out_f=jnp.eye(n, dtype=dtype),
                   out_c=jnp.zeros(n, dtype))


class StaticFeedback(Controller):
    """A controller whose force is a fixed linear map of the mount readings, ``u = R y``: it
    says R (`readout`), and its step, folded or not, is that product (`FrontEnd.static`)."""

    @abc.abstractmethod
    def readout(self):
        """The (4, 24) map R from the mount readings to the motor forces (N per unit)."""

    def init(self, dt):
        return ()

    def front_end(self, state):
        return FrontEnd.static(self.readout())

    def step_front(self, state, out, dt):
        return out, state

    def step(self, state, meas, dt):
        return self.step_via_front_end(state, meas, dt)
