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
``chassis_sensors`` (a class attribute, default False) asks the simulator for the chassis
sensors too (`ambujax.sensors`); ``check_ride(self, params, speed)`` (optional) is called on
concrete values before a ride, for checks of the controller's own.

The simulator applies the motors' smooth saturation to the commanded force and holds it over the
sample interval (zero-order hold). Internal states are recorded in the trajectory.
"""

from __future__ import annotations

import abc

import equinox as eqx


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
