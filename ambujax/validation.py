"""The validation layer: every ride is checked, on concrete values, before anything is compiled.

`check_ride` is what `ambujax.simulate` runs first; the optimizer, the sweeps and the command
line reach the simulator through it too, and check their own settings up front with the
primitives of `ambujax._checks` (ranges, numbers, whole numbers, choices). A bad value raises
`ValueError` naming the field, the value and what is allowed. What is checked:

- the vehicle (`ambujax.params.validate`: every field's range and the rules across fields);
- speed (0 < v ≤ `MAX_SPEED`), duration and sample interval (finite, positive, at least one
  sample), the sample interval against the model's fastest mode (the dt rule, below);
- the controller (every floating-point leaf finite; each controller checks its own ranges when
  it is built), the road (finite leaves; each road checks its own ranges), the configuration;
- a load change (a mass > 0 inside the AVI rectangle, joining inside the ride, and the vehicle
  after it valid) and sensor noise (finite, standard deviations ≥ 0).

**Traced values.** Inside `jax.jit`, `jax.vmap` or `jax.grad` the values are not known, so no
error can be raised on them. The simulator then evaluates the same rules inside the compiled
program (`ambujax.params.is_valid`, `fastest_frequency`) and marks a ride that breaks one as
failed (`ambujax.simulation.STATUS_INVALID`, `STATUS_COARSE_DT`): its metrics are NaN, never
numbers that read as comfort.

**The dt rule.** Between samples the plant and the ISO 2631 weighting filters are integrated
exactly (matrix exponential), so dt does not make the integration inexact. What dt limits is
everything sampled: the controller acts once per sample (zero-order hold), the road is
interpolated linearly between samples, and the comfort metrics (r.m.s., VDV, MTVV, peaks) are
sums over the samples. Each is a quadrature of a signal whose fastest content is the fastest
mode of the model. With ``f_max`` (Hz) the highest undamped natural frequency of the model being
simulated (``√eig(M⁻¹K)``; about 15 Hz, the rear wheel hop, for the paper's vehicle) or the
highest transition frequency of the weighting filters (Wk's 12.5 Hz acceleration–velocity
transition; the band limits f1, f2 are not counted: they are integrated exactly and the signal
has no content there), the rule is

    dt ≤ 1 / (SAMPLES_PER_PERIOD · f_max),   SAMPLES_PER_PERIOD = 10,

ten samples per period of the fastest mode: 6.65 ms for the paper's vehicle (rear wheel hop,
15.0 Hz), whose default is 1 ms. Measured on the paper's vehicle against dt = 0.1 ms (5 s rides:
step and Watt hump at 20 km/h, ISO 8608 class C at 60 km/h; non-isolated passive, isolated
passive and skyhook 3000 N s/m): at 7 ms, just past the limit, a_w is within 1.1 % and VDV within
1.3 % in every case; at 10 ms up to 2.1 % and 2.8 %; at 50 ms, the kind of setting the rule is
there to stop, up to 26 % and 29 %.

What the rule does not cover is a controller's own sampled dynamics. The MRAC's adaptive laws
are stepped once per sample, and their speed grows with the adaptation rates and the signal
amplitude, so no fixed frequency describes them: with adaptation rates Γ = 1e7 (the
`MRAC.from_params` default until issue 13; it is now 3e6), a_w at dt = 1 ms differs from dt = 0.1 ms by 1.2 % (step), 2.7 %
(Watt hump) and 15 % (class C), and at 4 ms by 70–620 %. Check an adaptive design's results for
convergence in dt.

A fast but overdamped pole (a very stiff damper) is no mode: it has no natural frequency of its
own in ``√eig(M⁻¹K)`` and the exact discretization handles it at any dt. `check_ride` refuses a
coarser dt; ``allow_coarse_dt=True`` runs it with a `CoarseSampleWarning`.
"""

from __future__ import annotations

import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from . import _linalg
from . import _xla
from . import comfort
from . import model as _model
from . import params as P
from ._checks import (POSITIVE, Range, check_range, concrete_call, finite_leaves, is_traced,
                      numbers_array)

SAMPLES_PER_PERIOD = 10
"""Samples per period of the model's fastest mode that the dt rule asks for (-)."""
MAX_SPEED = 100.0
"""Largest vehicle speed accepted (m/s; 360 km/h, beyond any ambulance)."""
SPEED = Range(0.0, MAX_SPEED, low_open=True)
"""Allowed vehicle speed (m/s)."""


class CoarseSampleWarning(UserWarning):
    """The sample interval breaks the dt rule and the caller asked to run it anyway."""


def _filter_frequency() -> float:
    """Highest transition frequency of the Wk and Wj weightings (Hz), band limits excluded."""
    fs = []
    for name in ("Wk", "Wj"):
        w = comfort.WEIGHTINGS[name]
        fs += [f for f in (w.f3, w.f4, w.f5, w.f6) if f is not None and math.isfinite(f)]
    return max(fs)


FILTER_FREQUENCY = _filter_frequency()
"""The weighting filters' part of ``f_max`` (Hz): Wk's a–v transition, 12.5 Hz."""


def fastest_frequency(params: P.Params, config: str = "isolated") -> jax.Array:
    """``f_max`` of the dt rule (Hz): the highest undamped natural frequency of the model
    (``√λ_max`` of ``K v = λ M v``, by `ambujax._linalg.largest_generalized_eigenvalue`:
    element-wise operations only, so that it works under `jax.jit` and `jax.vmap` without
    LAPACK calls) or
    `FILTER_FREQUENCY`, whichever is higher. No gradient flows through it."""
    model = _model.build_model(jax.lax.stop_gradient(params), config)
    w2 = _linalg.largest_generalized_eigenvalue(model.mass, model.stiffness)
    f_plant = jnp.sqrt(jnp.maximum(w2, 0.0)) / (2 * jnp.pi)
    return jnp.maximum(f_plant, FILTER_FREQUENCY)


@_xla.jit
def _mass_stiffness(params, config):
    model = _model.build_model(params, config)
    return model.mass, model.stiffness


def dt_fits(dt, f_max):
    """The dt rule itself, ``dt · SAMPLES_PER_PERIOD · f_max ≤ 1`` (with a relative slack of
    1e-9 for rounding), on numbers or on traced arrays."""
    return dt * SAMPLES_PER_PERIOD * f_max <= 1.0 + 1e-9


def max_dt(params: P.Params, config: str = "isolated") -> float:
    """The largest sample interval the dt rule allows for concrete `params` (s).

    The same rule as `fastest_frequency`, with the eigenvalues taken on the host (LAPACK's
    generalized symmetric solver through scipy): M and K come from one small compiled
    function, which keeps this check cheap on a first call."""
    m, k = (np.asarray(a, dtype=float) for a in concrete_call(_mass_stiffness, params, config))
    w2 = scipy.linalg.eigh(k, m, eigvals_only=True)
    f_max = max(math.sqrt(max(float(w2.max()), 0.0)) / (2 * math.pi), FILTER_FREQUENCY)
    return 1.0 / (SAMPLES_PER_PERIOD * f_max)


def check_dt(params: P.Params, config: str, dt: float, allow_coarse_dt: bool = False) -> None:
    """Refuse (or, with `allow_coarse_dt`, warn about) a dt that breaks the dt rule."""
    limit = max_dt(params, config)
    if dt_fits(dt, 1.0 / (SAMPLES_PER_PERIOD * limit)):
        return
    text = (f"dt = {dt:g} s is too coarse for this vehicle: its fastest mode is "
            f"{1.0 / (SAMPLES_PER_PERIOD * limit):.3g} Hz, and the dt rule asks for "
            f"{SAMPLES_PER_PERIOD} samples per period, dt <= {limit:.3g} s "
            "(ambujax.validation explains the rule)")
    if not allow_coarse_dt:
        raise ValueError(f"{text}; use a smaller dt, or allow_coarse_dt=True "
                         "(--allow-coarse-dt) to run it anyway.")
    warnings.warn(f"{text}; running it anyway (allow_coarse_dt): the comfort metrics may be "
                  "off by several per cent.", CoarseSampleWarning, stacklevel=3)


MAX_SAMPLES = 2_000_000
"""Most samples one ride may have (duration / dt): 2000 s at 1 kHz, whose trajectory alone takes
about 1 GB. A longer ride is refused before anything is allocated; split it, or raise dt."""


def check_time(duration, dt) -> tuple[float, float]:
    """`duration` and `dt` (s) as floats: finite, positive, at least one sample and at most
    `MAX_SAMPLES`."""
    for name, v in (("dt", dt), ("duration", duration)):
        if is_traced(v):
            raise TypeError(f"{name} must be a concrete number of seconds (it fixes the number of "
                            "samples); under jax.jit close over it or mark it static.")
        if isinstance(v, (str, bytes, bool)):
            raise ValueError(f"{name} = {v!r} must be a number of seconds, not a "
                             f"{type(v).__name__}.")
        try:
            float(v)
        except (TypeError, ValueError):
            raise ValueError(f"{name} = {v!r} must be a number of seconds.") from None
        check_range(name, v, POSITIVE, "s")
    dt, duration = float(dt), float(duration)
    if duration < dt:
        raise ValueError(f"duration = {duration:g} s must be at least one sample (dt = {dt:g} s).")
    if duration / dt > MAX_SAMPLES:
        raise ValueError(f"duration = {duration:g} s at dt = {dt:g} s is {duration / dt:.3g} "
                         f"samples, more than one ride may have ({MAX_SAMPLES:,}); split the "
                         "ride or use a larger dt.")
    return duration, dt


def check_speed(speed) -> None:
    """Speed (m/s, a number or an array of them): finite, 0 < v ≤ `MAX_SPEED`."""
    numbers_array("speed", speed, None)  # text where a number belongs is refused by name
    check_range("speed", speed, SPEED, "m/s", "Speeds are m/s in the Python API (km/h / 3.6).")


def check_load_change(params: P.Params, change, duration: float, dt: float) -> None:
    """Payloads joining, leaving or moving during the ride (a `LoadChange` or a
    `LoadSchedule`): masses on the AVI rectangle, switch times inside the ride and at least one
    sample apart, and the vehicle valid in every stretch."""
    from .simulation import LoadChange, LoadSchedule

    if isinstance(change, LoadChange):
        what, sched = "load_change", change.schedule()
    elif isinstance(change, LoadSchedule):
        what, sched = "load_change (a LoadSchedule)", change
    else:
        raise TypeError("load_change must be an ambujax LoadChange or LoadSchedule, got "
                        f"{type(change).__name__}.")
    for t in sched.times:
        if not 0.0 < t < duration:
            where = ("load_change.time = " if isinstance(change, LoadChange)
                     else f"{what}: switch time ")
            raise ValueError(f"{where}{t!r} s must lie inside the ride (0, {duration:g}) s.")
    samples = [int(round(t / dt)) for t in sched.times]
    if any(b <= a for a, b in zip(samples, samples[1:])) or samples[0] < 1:
        raise ValueError(f"{what}: switch times {sched.times} s fall on the samples {samples} "
                         f"of dt = {dt:g} s; put them at least one sample apart and after the "
                         "first.")
    g = params.geometry
    single = isinstance(change, LoadChange)
    prefix = "load_change" if single else "load_change.schedule"
    for name, v, half in ((f"{prefix}.dx", change.dx if single else sched.dx, 0.5 * g.avi_length),
                          (f"{prefix}.dy", change.dy if single else sched.dy, 0.5 * g.avi_width)):
        if is_traced(v) or is_traced(half):
            continue
        check_range(name, v, Range(-float(half), float(half)), "m",
                    "The payload must stand on the compartment floor (the AVI rectangle, "
                    "measured from its centre).")
    if not is_traced((sched, params)):
        for j in range(len(sched.times) + 1):
            try:
                P.validate(sched.params_at(params, j))
            except ValueError as e:
                when = ("after the load change" if single else "at the start" if j == 0
                        else f"{what} after the change at {sched.times[j - 1]} s")
                raise ValueError(f"{when}: {e}") from None


def check_noise(noise) -> None:
    """Sensor noise: a `SensorNoise` (which checks its own ranges when it is built)."""
    from .simulation import SensorNoise

    if not isinstance(noise, SensorNoise):
        raise TypeError(f"noise must be an ambujax SensorNoise, got {type(noise).__name__}.")
    finite_leaves("noise", noise)


def check_feedforward(feedforward, n_steps: int) -> None:
    """A feedforward force table: shape ``(n_steps, 4)`` (N), finite where concrete."""
    if not is_traced(feedforward):
        try:
            feedforward = np.asarray(feedforward, float)
        except (TypeError, ValueError):
            raise ValueError(f"feedforward = {feedforward!r:.60} must be a ({n_steps}, 4) "
                             "array of forces (N), one per sample and AVI motor.") from None
    shape = np.shape(feedforward)
    if shape != (n_steps, 4):
        raise ValueError(f"feedforward has shape {shape}; it must be ({n_steps}, 4): one "
                         "commanded force (N) per sample of the ride (duration / dt samples) "
                         "and AVI motor (FL, FR, RL, RR).")
    if not is_traced(feedforward):
        bad = np.argwhere(~np.isfinite(np.asarray(feedforward, float)))
        if bad.size:
            k, m = (int(x) for x in bad[0])
            raise ValueError(f"feedforward[{k}, {m}] = {float(np.asarray(feedforward)[k, m])} "
                             f"is not finite ({len(bad)} entries in all); every scheduled "
                             "force must be a finite number of newtons.")


def check_ride(params, road, controller, *, config, speed, duration, dt, load_change=None,
               noise=None, allow_coarse_dt=False, feedforward=None) -> tuple[float, float]:
    """Everything `ambujax.simulate` is given, checked before it compiles anything (see the
    module docstring). **Returns:** `(duration, dt)` as floats."""
    from .controllers import Controller, Passive
    from .road import Road

    _model._check_config(config)
    if not isinstance(params, P.Params):
        raise TypeError(f"params must be ambujax.Params, got {type(params).__name__}.")
    if not isinstance(road, Road):
        raise TypeError(f"road must be an ambujax.road.Road, got {type(road).__name__}.")
    if not isinstance(controller, Controller):
        raise TypeError(f"controller must be an ambujax.controllers.Controller, got "
                        f"{type(controller).__name__}.")
    if config == "nonisolated" and not isinstance(controller, Passive):
        raise ValueError(
            f"config='nonisolated' has no AVI motors, so controller {type(controller).__name__} "
            "cannot act; use config='isolated' or the Passive controller.")
    duration, dt = check_time(duration, dt)
    check_speed(speed)
    if np.ndim(speed) != 0:
        raise ValueError(f"speed has shape {np.shape(speed)}; one ride has one speed (m/s), a "
                         "scalar. For several speeds, jax.vmap the simulation over them.")
    finite_leaves(f"controller {type(controller).__name__}", controller)
    if hasattr(controller, "check_ride") and not is_traced(speed):
        controller.check_ride(params, speed)  # the controller's own concrete checks
    finite_leaves(f"road {type(road).__name__}", road)
    P._check_structure(params)
    if not is_traced(params):
        P.validate(params)
        check_dt(params, config, dt, allow_coarse_dt)
    if load_change is not None:
        check_load_change(params, load_change, duration, dt)
    if noise is not None:
        check_noise(noise)
    if feedforward is not None:
        if config == "nonisolated":
            raise ValueError("config='nonisolated' has no AVI motors, so a feedforward force "
                             "cannot act; use config='isolated'.")
        check_feedforward(feedforward, int(round(duration / dt)))
    return duration, dt


__all__ = ["CoarseSampleWarning", "FILTER_FREQUENCY", "MAX_SAMPLES", "MAX_SPEED",
           "SAMPLES_PER_PERIOD", "SPEED",
           "check_dt", "check_feedforward", "check_load_change", "check_noise", "check_ride", "check_speed",
           "check_time", "dt_fits", "fastest_frequency", "max_dt"]
