"""Static output feedback of the measured mount signals.

Each motor force is a fixed linear combination of the sixteen mount readings the other
controllers also use (`ambujax.sensors.Measurement`, corner order FL, FR, RL, RR):

    F = −K y,    y = [stroke (4), stroke rate (4), compartment velocity (4), body velocity (4)]

with ``K`` a (4, 16) gain matrix: N/m on the stroke columns, N s/m on the others. A diagonal
``K`` on the compartment-velocity block is the skyhook (`ambujax.Skyhook`); on the stroke and
stroke-rate blocks a spring and a damper in parallel with the air spring. The off-diagonal
entries couple the mounts: the rear motors may react to what the front mounts measure, which the
body meets one wheelbase earlier. The accelerations are not fed back (their direct feedthrough
of the held motor force would make the gain an algebraic loop through the sample hold).

The controller has no state and no model; its 64 gains are the design optimizer's variables
(registered as ``"sof"``, tunable ``gain``), together with the air spring and the damper.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._checks import FINITE, is_traced
from .. import sensors as _sensors
from .base import StaticFeedback
from .registry import ControllerSpec, Tunable, register

SIGNALS = ("stroke", "stroke_rate", "comp_velocity", "body_velocity")
"""The fed-back `Measurement` fields, in the order of the gain's column blocks."""
N_OUTPUTS = 4 * len(SIGNALS)
"""Columns of the gain: four mounts per signal."""
UNITS = ("N/m", "N s/m", "N s/m", "N s/m")
"""Unit of each column block of the gain (force per unit of its signal)."""

DEFAULT_SKYHOOK = 3000.0
"""The default gain's compartment-velocity diagonal (N s/m): the default skyhook
(`ambujax.controllers.skyhook.DEFAULT_GAIN`), the start of the design optimizer."""
STROKE_BOUND = 5e4
"""Optimizer bound on every stroke gain, ±(N/m): about twice the air spring's rate at 10 L."""
VELOCITY_BOUND = 2e4
"""Optimizer bound on every velocity gain, ±(N s/m): about seven times the default skyhook."""


def default_gain():
    """The (4, 16) default gain: the skyhook, ``DEFAULT_SKYHOOK`` on the diagonal of the
    compartment-velocity block, zero elsewhere."""
    k = np.zeros((4, N_OUTPUTS))
    k[:, 8:12] = DEFAULT_SKYHOOK * np.eye(4)
    return k


def _gain(x):
    try:
        return jnp.asarray(x, float)
    except (TypeError, ValueError):
        raise ValueError(f"OutputFeedback.gain = {x!r} must be a (4, {N_OUTPUTS}) array of "
                         "numbers (N/m on the stroke columns, N s/m on the others).") from None


class OutputFeedback(StaticFeedback):
    """Static output feedback ``F = −K y`` of the sixteen mount readings (module docstring)."""

    gain: jax.Array = eqx.field(converter=_gain)
    """(4, 16) gain: rows the motors, columns ``[stroke, stroke rate, compartment velocity, body
    velocity]`` at FL, FR, RL, RR (N/m on the stroke block, N s/m on the others)."""

    def __check_init__(self):
        if jnp.shape(self.gain) != (4, N_OUTPUTS):
            raise ValueError(f"OutputFeedback.gain has shape {jnp.shape(self.gain)}; it must be "
                             f"(4, {N_OUTPUTS}): one row per motor, one column per mount "
                             f"reading ({', '.join(SIGNALS)}, four mounts each).")
        if not is_traced(self.gain):  # tracers: skipped (a traced NaN fails the ride instead)
            bad = np.argwhere(~np.isfinite(np.asarray(self.gain)))
            if bad.size:
                i, j = (int(x) for x in bad[0])
                raise ValueError(
                    f"OutputFeedback.gain[{i}, {j}] = {float(self.gain[i, j])} is not finite "
                    f"({len(bad)} entr{'y' if len(bad) == 1 else 'ies'} in all); every gain "
                    f"must be a finite number ({UNITS[j // 4]} in column {j}).")

    def readout(self):
        """``−K`` on the mount readings it feeds back (`SIGNALS`), zero on the accelerations."""
        return _sensors.readout(4, self.gain.dtype, **{
            name: -self.gain[:, 4 * i:4 * i + 4] for i, name in enumerate(SIGNALS)})


def _gain_units(shape):
    """Units of the (4, 16) gain's entries, C order: N/m on columns 0–3, N s/m on the others."""
    rows, cols = shape
    return [UNITS[j // 4] for _ in range(rows) for j in range(cols)]


def _bounds():
    hi = np.concatenate([np.full((4, 4), STROKE_BOUND), np.full((4, 12), VELOCITY_BOUND)],
                        axis=1)
    return -hi, hi


_LOWER, _UPPER = _bounds()

SPEC = register(ControllerSpec(
    name="sof", cls=OutputFeedback, build=lambda params, gain: OutputFeedback(gain),
    tunables=(Tunable("gain", default_gain(), _LOWER, _UPPER, "linear", "N/m | N s/m",
                      "output-feedback gain (motors x mount readings)", FINITE,
                      element_units=_gain_units),),
    summary="static output feedback of the 16 mount readings (strokes, stroke rates, "
            "compartment and body velocities) to the four motors"))
