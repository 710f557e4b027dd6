"""Ride comfort of the patient by ISO 2631-1: frequency weightings, vibration metrics, classes.

The human body does not feel every frequency alike. ISO 2631-1:1997 (Annex A) and ISO 8041
describe that sensitivity as a *frequency weighting*: a fixed linear filter applied to the
measured acceleration before any statistic is taken. Each weighting is the product of

* a band limit — a 2-pole Butterworth high-pass at `f1` and low-pass at `f2` (Q = 1/√2),
* an acceleration–velocity transition
  `H_t(s) = (1 + s/ω3) / (1 + s/(Q4 ω4) + s²/ω4²)`,
* an upward step
  `H_s(s) = (1 + s/(Q5 ω5) + s²/ω5²) / (1 + s/(Q6 ω6) + s²/ω6²) · (ω5/ω6)²`, which is
  `(ω5/ω6)²` at low frequency and 1 at high frequency (for Wk that is the dip to ≈ 0.5 below
  2 Hz and ≈ 1 at 5–8 Hz of the standard's tables),
* a gain `K`,

with `ωi = 2π fi`. A stage whose frequencies are infinite is absent (equal to 1).

This module provides

* the weightings as parameter records (`WEIGHTINGS`), their exact frequency response
  (`weighting_response`) and a well-conditioned continuous state-space realization
  (`weighting_state_space`) that the simulator can append to the plant,
* `weight`, which filters a sampled signal exactly (first-order-hold input, matrix exponential),
* the metrics of a weighted signal — r.m.s. `a_w`, running r.m.s., MTVV, VDV, crest factor and
  the vector total value — all pure JAX functions that work under `jax.jit`, `jax.vmap` and
  `jax.grad`,
* the host-side comfort labels of ISO 2631-1 Annex C (`comfort_class`, `comfort_classes`).

Units: translational accelerations in m/s², rotational ones in rad/s² (weighting We), frequencies
in Hz, times in s. Signals have time along axis 0.
"""

from __future__ import annotations

import dataclasses
import math
import types
from collections.abc import Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ._checks import POSITIVE, check_range
from ._lti import c2d

__all__ = [
    "COMFORT_CLASSES",
    "WEIGHTINGS",
    "WeightingParameters",
    "comfort_class",
    "comfort_classes",
    "crest_factor",
    "mtvv",
    "rms",
    "running_rms",
    "total_value",
    "vdv",
    "weight",
    "weighting_response",
    "weighting_state_space",
]

_Q_BAND = 1.0 / math.sqrt(2.0)  # Q1 = Q2 of the Butterworth band limits


# --------------------------------------------------------------------------------------------
# Weighting parameters
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class WeightingParameters:
    """Parameters of one ISO 2631-1 / ISO 8041 frequency weighting (all frequencies in Hz).

    An absent stage has infinite frequencies (`math.inf`) and `None` for its quality factor.
    Only the combinations used by the standard are accepted: the a–v transition may lack `f3`
    (a pure low-pass, as in Wf) or be absent altogether; the upward step is present or absent
    as a whole.
    """

    f1: float
    """High-pass band-limit corner (Hz)."""
    f2: float
    """Low-pass band-limit corner (Hz)."""
    f3: float
    """Zero of the acceleration–velocity transition (Hz); `math.inf` if absent."""
    f4: float
    """Pole pair of the acceleration–velocity transition (Hz); `math.inf` if absent."""
    Q4: float | None
    """Quality factor of the `f4` pole pair; `None` if absent."""
    f5: float
    """Zero pair of the upward step (Hz); `math.inf` if absent."""
    Q5: float | None
    """Quality factor of the `f5` zero pair; `None` if absent."""
    f6: float
    """Pole pair of the upward step (Hz); `math.inf` if absent."""
    Q6: float | None
    """Quality factor of the `f6` pole pair; `None` if absent."""
    K: float = 1.0
    """Gain (dimensionless)."""

    def __post_init__(self):
        for field in ("f1", "f2", "K"):
            value = getattr(self, field)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{field} = {value!r} must be a finite positive number.")
        if math.isfinite(self.f4):
            if self.Q4 is None or not self.Q4 > 0:
                raise ValueError(f"f4 = {self.f4} Hz is finite, so Q4 must be positive.")
            if not self.f3 > 0:
                raise ValueError(f"f3 = {self.f3!r} must be positive (math.inf if absent).")
        elif math.isfinite(self.f3):
            raise ValueError(
                f"f3 = {self.f3} Hz without f4 gives an improper transfer function; "
                "set f3 = math.inf too (no a-v transition)."
            )
        if math.isfinite(self.f5) != math.isfinite(self.f6):
            raise ValueError("The upward step needs both f5 and f6 finite, or both math.inf.")
        if math.isfinite(self.f5):
            for f, q in (("f5", self.Q5), ("f6", self.Q6)):
                if q is None or not q > 0 or not getattr(self, f) > 0:
                    raise ValueError(f"{f} and its quality factor must be positive.")

    @property
    def has_transition(self) -> bool:
        """Whether the acceleration–velocity transition stage is present."""
        return math.isfinite(self.f4)

    @property
    def has_step(self) -> bool:
        """Whether the upward-step stage is present."""
        return math.isfinite(self.f5)


_INF = math.inf

# ISO 8041:2005 Table 3 / ISO 2631-1:1997 Table A.2 (as reproduced in the Larson Davis HVM200
# reference manual, Table 3.1, "source: ISO 8041"; Wk also in docs/design/model.md §4).
WEIGHTINGS: Mapping[str, WeightingParameters] = types.MappingProxyType(
    {
        # Vertical (z) acceleration, seated/standing/recumbent (pelvis) — health & comfort.
        "Wk": WeightingParameters(0.4, 100.0, 12.5, 12.5, 0.63, 2.37, 0.91, 3.35, 0.91, 1.0),
        # Horizontal (x, y) acceleration; recumbent vertical is Wk, recumbent horizontal Wd.
        "Wd": WeightingParameters(0.4, 100.0, 2.0, 2.0, 0.63, _INF, None, _INF, None, 1.0),
        # Motion sickness, vertical acceleration (0.1–0.5 Hz).
        "Wf": WeightingParameters(0.08, 0.63, _INF, 0.25, 0.86, 0.0625, 0.80, 0.10, 0.80, 1.0),
        # Seat-back, x direction.
        "Wc": WeightingParameters(0.4, 100.0, 8.0, 8.0, 0.63, _INF, None, _INF, None, 1.0),
        # Rotational acceleration (rad/s²), all axes.
        "We": WeightingParameters(0.4, 100.0, 1.0, 1.0, 0.63, _INF, None, _INF, None, 1.0),
        # Vertical acceleration under the head of a recumbent person.
        "Wj": WeightingParameters(0.4, 100.0, _INF, _INF, None, 3.75, 0.91, 5.32, 0.91, 1.0),
    }
)


def _lookup(name) -> WeightingParameters:
    if isinstance(name, WeightingParameters):
        return name
    if isinstance(name, str) and name in WEIGHTINGS:
        return WEIGHTINGS[name]
    raise ValueError(
        f"Unknown frequency weighting {name!r}; valid names are: {', '.join(WEIGHTINGS)} "
        "(or pass a WeightingParameters record)."
    )


def weighting_response(name, f_hz) -> jax.Array:
    """Complex frequency response `W(j 2π f)` of a frequency weighting.

    Evaluated directly from the factored transfer function of ISO 2631-1 Annex A (not from the
    state-space realization), so the two can be checked against each other.

    **Arguments:**

    - `name`: weighting name, one of `WEIGHTINGS` (`"Wk"`, `"Wd"`, `"Wf"`, `"Wc"`, `"We"`,
      `"Wj"`), or a `WeightingParameters` record.
    - `f_hz`: frequencies (Hz), an array of any shape.

    **Returns:** complex array of the same shape as `f_hz` (dimensionless: weighted acceleration
    per unit acceleration).

    **Raises:** `ValueError` for an unknown name.
    """
    p = _lookup(name)
    f = jnp.asarray(f_hz)
    f = f.astype(jnp.result_type(f, 0.0))
    s = (2j * math.pi) * f
    w1, w2 = 2 * math.pi * p.f1, 2 * math.pi * p.f2
    h = s**2 / (s**2 + (w1 / _Q_BAND) * s + w1**2)
    h = h * w2**2 / (s**2 + (w2 / _Q_BAND) * s + w2**2)
    if p.has_transition:
        w4 = 2 * math.pi * p.f4
        num = 1.0 + (s / (2 * math.pi * p.f3) if math.isfinite(p.f3) else 0.0)
        h = h * num / (1.0 + s / (p.Q4 * w4) + s**2 / w4**2)
    if p.has_step:
        w5, w6 = 2 * math.pi * p.f5, 2 * math.pi * p.f6
        h = h * (1.0 + s / (p.Q5 * w5) + s**2 / w5**2) / (1.0 + s / (p.Q6 * w6) + s**2 / w6**2)
        h = h * (w5 / w6) ** 2
    return p.K * h


# --------------------------------------------------------------------------------------------
# State-space realization
# --------------------------------------------------------------------------------------------


def _section(omega: float, q: float, n2: float, n1: float, n0: float):
    """One second-order section `(n2 s² + n1 s + n0) / (s² + (ω/Q) s + ω²)` in state space.

    States are `q = ω²/D(s)·u` (unit DC gain) and `z = q̇/ω`, so every entry of `A` and `B` is
    of the order of `ω` and the states are of the order of the input: a balanced-looking,
    well-conditioned form whatever the corner frequency.
    """
    a = omega * np.array([[0.0, 1.0], [-1.0, -1.0 / q]])
    b = np.array([[0.0], [omega]])
    # N/D = n2 + ((n1 - n2 ω/Q) s + (n0 - n2 ω²)) / D, and s·u/D = z/ω, u/D = q/ω².
    c = np.array([[(n0 - n2 * omega**2) / omega**2, (n1 - n2 * omega / q) / omega]])
    d = np.array([[n2]])
    return a, b, c, d


def _sections(p: WeightingParameters):
    w1, w2 = 2 * math.pi * p.f1, 2 * math.pi * p.f2
    secs = [
        _section(w1, _Q_BAND, 1.0, 0.0, 0.0),  # high-pass s²/D
        _section(w2, _Q_BAND, 0.0, 0.0, w2**2),  # low-pass ω2²/D
    ]
    if p.has_transition:
        w4 = 2 * math.pi * p.f4
        n1 = w4**2 / (2 * math.pi * p.f3) if math.isfinite(p.f3) else 0.0
        secs.append(_section(w4, p.Q4, 0.0, n1, w4**2))  # ω4² (1 + s/ω3) / D
    if p.has_step:
        w5, w6 = 2 * math.pi * p.f5, 2 * math.pi * p.f6
        # (ω5/ω6)² (1 + s/(Q5ω5) + s²/ω5²)/(1 + s/(Q6ω6) + s²/ω6²) = (s² + ω5 s/Q5 + ω5²)/D6
        secs.append(_section(w6, p.Q6, 1.0, w5 / p.Q5, w5**2))
    return secs


def _series(first, second):
    """State space of `second ∘ first` (the output of `first` drives `second`)."""
    a1, b1, c1, d1 = first
    a2, b2, c2, d2 = second
    n1, n2 = a1.shape[0], a2.shape[0]
    a = np.zeros((n1 + n2, n1 + n2))
    a[:n1, :n1] = a1
    a[n1:, :n1] = b2 @ c1
    a[n1:, n1:] = a2
    b = np.concatenate([b1, b2 @ d1])
    c = np.concatenate([d2 @ c1, c2], axis=1)
    return a, b, c, d2 @ d1


def weighting_state_space(name, dtype=jnp.float64):
    """Continuous-time SISO state-space realization `(A, B, C, D)` of a frequency weighting.

    `ẋ = A x + B a(t)`, `a_w = C x + D a(t)`. Built as a cascade of second-order sections
    (high-pass, low-pass, a–v transition, upward step; absent stages are left out), each in a
    scaled companion form whose entries are of the order of its corner frequency — never from
    expanded polynomial coefficients, whose dynamic range would ruin the conditioning. The
    gain `K` is carried by `C` and `D`.

    **Arguments:**

    - `name`: weighting name (one of `WEIGHTINGS`) or a `WeightingParameters` record.
    - `dtype`: floating dtype of the returned arrays (`jnp.float64` by default; `None` means
      JAX's default float).

    **Returns:** `(A, B, C, D)` as jnp arrays of shapes `(n, n)`, `(n, 1)`, `(1, n)`, `(1, 1)`,
    with `n` = 2 × number of stages (6 or 8). `A` has units 1/s; `C x` is in the unit of the
    input (m/s² or rad/s²). `D` is zero for every standard weighting (all are strictly proper).

    **Raises:** `ValueError` for an unknown name.
    """
    p = _lookup(name)
    system = None
    for sec in _sections(p):
        system = sec if system is None else _series(system, sec)
    a, b, c, d = system
    dtype = jnp.result_type(float) if dtype is None else dtype
    return (
        jnp.asarray(a, dtype),
        jnp.asarray(b, dtype),
        jnp.asarray(p.K * c, dtype),
        jnp.asarray(p.K * d, dtype),
    )


# --------------------------------------------------------------------------------------------
# Filtering a sampled signal
# --------------------------------------------------------------------------------------------


def weight(signal, dt, name) -> jax.Array:
    """Apply a frequency weighting to a uniformly sampled signal.

    The signal is taken as piecewise linear between samples (first-order hold) and the
    weighting filter is integrated exactly over each interval by the matrix exponential
    (`ambujax._lti.c2d`), in one `jax.lax.scan`, starting from a zero filter state. The output
    at sample `k` is the continuous filter output at `t_k`; it is exact for a piecewise-linear
    input.

    **Arguments:**

    - `signal`: array of shape `(N, ...)`: time along axis 0, any number of trailing axes
      (each trailing channel is filtered independently). Acceleration in m/s² (or rad/s² for
      We).
    - `dt`: sample interval (s); may be a traced scalar.
    - `name`: weighting name (one of `WEIGHTINGS`) or a `WeightingParameters` record; static.

    **Returns:** the weighted signal, same shape as `signal` and in the same unit, with the
    floating dtype of `signal` (promoted with `dt`).

    Differentiable with respect to `signal` and `dt`; works under `jax.jit` (with `name`
    static) and `jax.vmap`.
    """
    params = _lookup(name)
    check_range("dt", dt, POSITIVE, "s")  # a traced dt is not checked
    signal = jnp.asarray(signal)
    if signal.ndim == 0:
        raise ValueError("signal must have a time axis (axis 0); got a scalar.")
    if signal.shape[0] == 0:
        raise ValueError("signal has no samples (axis 0 has length 0).")
    n_samples = signal.shape[0]
    dtype = jnp.result_type(signal, dt, 0.0)
    a, b, c, d = weighting_state_space(params, dtype=dtype)
    n = a.shape[0]
    phi, _, g_0, g_1 = c2d(a, jnp.zeros((n, 0), dtype), b, jnp.asarray(dt, dtype))
    w = signal.astype(dtype).reshape(n_samples, -1)  # (N, M) channels

    def step(x, pair):
        w_k, w_k1 = pair  # (M,), (M,)
        y_k = (c @ x)[0] + d[0, 0] * w_k
        x_next = phi @ x + g_0 @ w_k[None, :] + g_1 @ w_k1[None, :]
        return x_next, y_k

    x0 = jnp.zeros((n, w.shape[1]), dtype)
    x_last, y = jax.lax.scan(step, x0, (w[:-1], w[1:]))
    y_last = (c @ x_last)[0] + d[0, 0] * w[-1]
    y = jnp.concatenate([y, y_last[None, :]], axis=0)
    return y.reshape(signal.shape)


# --------------------------------------------------------------------------------------------
# Metrics of a weighted signal
# --------------------------------------------------------------------------------------------


def _safe_root(x, power):
    """`x ** power` for `x ≥ 0` with a zero (not NaN) gradient at `x = 0`; NaN stays NaN.

    The plain root has an infinite slope at zero; a quiet stretch of signal would then turn
    every gradient through `jnp.max` or a sum into NaN (0 · ∞). A NaN (a failed simulation) is
    passed on, never turned into 0, which would read as perfect comfort.
    """
    positive = x > 0
    return jnp.where(positive, jnp.where(positive, x, 1.0) ** power, jnp.where(x == 0, 0.0, x))


def _window_samples(dt, tau) -> int:
    try:
        dt_f, tau_f = float(dt), float(tau)
    except (TypeError, jax.errors.ConcretizationTypeError) as err:  # traced dt/tau
        raise TypeError(
            "dt and tau must be concrete numbers (the window length is a number of samples); "
            "under jax.jit pass them as static arguments or close over them."
        ) from err
    if not (math.isfinite(dt_f) and dt_f > 0):
        raise ValueError(f"dt = {dt_f} s must be a positive number of seconds.")
    if not math.isfinite(tau_f):
        raise ValueError(f"tau = {tau_f} s must be finite.")
    m = int(round(tau_f / dt_f))
    if m < 1:
        raise ValueError(f"tau = {tau_f} s is shorter than one sample (dt = {dt_f} s).")
    return m


def rms(a) -> jax.Array:
    """Weighted r.m.s. acceleration `a_w = (mean a²)^(1/2)` (ISO 2631-1 §6.1).

    **Arguments:**

    - `a`: weighted acceleration, time along axis 0, shape `(N, ...)` (m/s² or rad/s²).

    **Returns:** `a_w` of shape `a.shape[1:]`, same unit as `a`. Its gradient at an all-zero
    signal is taken as zero.
    """
    a = jnp.asarray(a)
    return _safe_root(jnp.mean(a * a, axis=0), 0.5)


def running_rms(a, dt, tau=1.0) -> jax.Array:
    """Running r.m.s. with linear integration over the last `tau` seconds (ISO 2631-1 §6.3.1).

    `a_w(t_k) = ( (1/m) Σ_{j=k-m+1}^{k} a_j² )^(1/2)` with `m = round(tau/dt)` samples, i.e. the
    standard's `[(1/τ) ∫_{t-τ}^{t} a_w² dt]^(1/2)` by the rectangle rule with `τ` rounded to a
    whole number of samples.

    **Start of the record:** for `t_k < τ` the window reaches back before the first sample; the
    signal there is taken as zero and the sum is still divided by the full window `m` (the
    standard's formula applied literally to a record that starts from rest). The window is
    thus effectively shorter at the start and the running r.m.s. rises from zero, never
    over-weighting the first few samples (which dividing by the elapsed time would do: one
    sample would count as a whole second).

    **Arguments:**

    - `a`: weighted acceleration, time along axis 0, shape `(N, ...)` (m/s² or rad/s²).
    - `dt`: sample interval (s), a concrete number (static under `jax.jit`).
    - `tau`: integration time (s), concrete; 1 s as recommended for MTVV.

    **Returns:** running r.m.s., same shape and unit as `a`.
    """
    a = jnp.asarray(a)
    m = _window_samples(dt, tau)
    return _safe_root(_window_sums(a * a, m) / m, 0.5)


def _window_sums(x, m):
    """``Σ_{j=k−m+1}^{k} x_j`` for every k (zeros before the first sample), along axis 0.

    In blocks of m samples: with ``P`` the running sums inside each block and ``T`` the blocks'
    totals, the window that ends at position i of block b is ``P_b(i) + (T_{b−1} − P_{b−1}(i))``
    — O(N) work where a sliding window is O(N m). The cancellation in ``T − P`` costs an
    absolute error of about one unit of rounding of the previous block's sum (not of the whole
    record's, as one running sum would): a quiet window right after a loud one is exact to the
    loud one's rounding, not to its own. Tiny negative results of that rounding are clipped to
    0; NaN stays NaN."""
    n = x.shape[0]
    nb = -(-n // m)
    rest = x.shape[1:]
    pad = ((0, nb * m - n),) + ((0, 0),) * len(rest)
    p = jnp.cumsum(jnp.pad(x, pad).reshape((nb, m) + rest), axis=1)
    zero = jnp.zeros((1,) + p.shape[1:], x.dtype)
    before = jnp.concatenate([zero, p[:-1]])  # the previous block's running sums
    total = p + (before[:, -1:] - before)
    return jnp.maximum(total.reshape((nb * m,) + rest)[:n], 0.0)


def mtvv(a, dt, tau=1.0) -> jax.Array:
    """Maximum transient vibration value: the largest running r.m.s. (ISO 2631-1 §6.3.1).

    **Arguments:** as `running_rms` (`dt`, `tau` in s, concrete).

    **Returns:** MTVV of shape `a.shape[1:]` (m/s² or rad/s²). Uses `jnp.max`: the gradient
    flows to the arg-max sample only.
    """
    return jnp.max(running_rms(a, dt, tau), axis=0)


def vdv(a, dt) -> jax.Array:
    """Fourth-power vibration dose value `VDV = (∫ a⁴ dt)^(1/4)` (ISO 2631-1 §6.3.2).

    The integral is the rectangle sum `Σ a_k⁴ dt` over all samples (exact for a periodic,
    adequately sampled signal over whole periods).

    **Arguments:**

    - `a`: weighted acceleration, time along axis 0, shape `(N, ...)` (m/s²).
    - `dt`: sample interval (s); may be traced.

    **Returns:** VDV of shape `a.shape[1:]` (m/s^1.75).
    """
    check_range("dt", dt, POSITIVE, "s")  # a traced dt is not checked
    a = jnp.asarray(a)
    a2 = a * a
    return _safe_root(jnp.sum(a2 * a2, axis=0) * dt, 0.25)


def crest_factor(a) -> jax.Array:
    """Crest factor: peak over r.m.s., `max |a| / a_w` (ISO 2631-1 §6.2.1).

    **Arguments:**

    - `a`: weighted acceleration, time along axis 0, shape `(N, ...)`.

    **Returns:** dimensionless crest factor of shape `a.shape[1:]` (NaN for an all-zero
    signal). The standard calls the basic r.m.s. method normally sufficient for crest factors
    up to 9.
    """
    a = jnp.asarray(a)
    return jnp.max(jnp.abs(a), axis=0) / rms(a)


def total_value(components, k=1.0) -> jax.Array:
    """Vibration total value `a_v = (Σ_i k_i² a_i²)^(1/2)` over axes (ISO 2631-1 §6.5, §8.2.2).

    **Arguments:**

    - `components`: the per-axis values `a_i` (e.g. weighted r.m.s. of x, y, z in m/s²), either
      an array with the axes along axis 0 (shape `(n, ...)`) or a sequence of `n` equally
      shaped arrays/scalars.
    - `k`: multiplying factors, a scalar (same for every axis; 1 by default, as for comfort
      of a seated person's seat-surface translational axes) or a sequence of `n` factors.
      Rotational components (rad/s²) need `k` in m/rad to give m/s².

    **Returns:** the total value, shape `components.shape[1:]`.

    **Raises:** `ValueError` if `k` does not have one factor per component.
    """
    if isinstance(components, Sequence) and not isinstance(components, (str, bytes)):
        comps = jnp.stack([jnp.asarray(c) for c in components])
    else:
        comps = jnp.asarray(components)
    if comps.ndim == 0:
        raise ValueError("components must have the axes along axis 0; got a scalar.")
    kk = jnp.asarray(k, jnp.result_type(comps, 0.0))
    if kk.ndim == 0:
        kk = jnp.broadcast_to(kk, comps.shape[:1])
    elif kk.shape != comps.shape[:1]:
        raise ValueError(
            f"k has shape {kk.shape} but there are {comps.shape[0]} components; give a scalar "
            "or one factor per component."
        )
    kk = kk.reshape(kk.shape + (1,) * (comps.ndim - 1))
    weighted = kk * comps
    return _safe_root(jnp.sum(weighted * weighted, axis=0), 0.5)


# --------------------------------------------------------------------------------------------
# Comfort classes (host side)
# --------------------------------------------------------------------------------------------

COMFORT_CLASSES: tuple[str, ...] = (
    "not uncomfortable",
    "a little uncomfortable",
    "fairly uncomfortable",
    "uncomfortable",
    "very uncomfortable",
    "extremely uncomfortable",
)
"""The labels of ISO 2631-1 Annex C, from the least to the most uncomfortable."""

# ISO 2631-1:1997 Annex C.2.3 ranges (m/s²): lower bound, upper bound of each label.
_CLASS_RANGES = (
    (0.0, 0.315),
    (0.315, 0.63),
    (0.5, 1.0),
    (0.8, 1.6),
    (1.25, 2.5),
    (2.0, math.inf),
)
# One label per value: cut at 0.315 and, where neighbouring ranges overlap, at the geometric
# mean of the overlap (the ranges are laid out on a logarithmic scale).
_CUTS = (
    0.315,
    math.sqrt(0.5 * 0.63),
    math.sqrt(0.8 * 1.0),
    math.sqrt(1.25 * 1.6),
    math.sqrt(2.0 * 2.5),
)


def _host_value(a_w) -> float:
    try:
        value = float(a_w)
    except jax.errors.ConcretizationTypeError as err:
        raise TypeError(
            "comfort_class works on concrete values only (call it outside jax.jit/grad)."
        ) from err
    except (TypeError, ValueError) as err:
        raise ValueError(f"a_w = {a_w!r} is not a number (m/s²).") from err
    if math.isnan(value):
        raise ValueError("a_w is NaN; a comfort class needs a real r.m.s. value (m/s²).")
    if value < 0:
        raise ValueError(f"a_w = {value} m/s² is negative; an r.m.s. value is never negative.")
    if math.isinf(value):
        raise ValueError("a_w is infinite; a comfort class needs a finite value (m/s²).")
    return value


def comfort_class(a_w) -> str:
    """The single ISO 2631-1 Annex C comfort label of a total vibration value (host side).

    Annex C gives overlapping ranges: < 0.315 m/s² not uncomfortable; 0.315–0.63 a little
    uncomfortable; 0.5–1 fairly uncomfortable; 0.8–1.6 uncomfortable; 1.25–2.5 very
    uncomfortable; > 2 extremely uncomfortable. To return one label, the scale is cut at 0.315
    and at the geometric mean of each overlap: √(0.5·0.63) ≈ 0.561, √(0.8·1) ≈ 0.894,
    √(1.25·1.6) ≈ 1.414, √(2·2.5) ≈ 2.236 m/s². A value equal to a cut gets the upper label.
    `comfort_classes` gives every label whose range holds the value.

    **Arguments:**

    - `a_w`: weighted r.m.s. (or total) acceleration (m/s²), a concrete number.

    **Returns:** one of `COMFORT_CLASSES`.

    **Raises:** `ValueError` for a negative, NaN or infinite value.
    """
    value = _host_value(a_w)
    index = sum(value >= cut for cut in _CUTS)
    return COMFORT_CLASSES[index]


def comfort_classes(a_w) -> tuple[str, ...]:
    """Every ISO 2631-1 Annex C comfort label whose range contains `a_w` (host side).

    The first range is open above (< 0.315 m/s²), the last open below (> 2 m/s²), the others
    closed; e.g. 0.6 m/s² is both "a little uncomfortable" and "fairly uncomfortable".

    **Arguments:**

    - `a_w`: weighted r.m.s. (or total) acceleration (m/s²), a concrete number.

    **Returns:** the labels, ordered from the least to the most uncomfortable (one or two).

    **Raises:** `ValueError` for a negative, NaN or infinite value.
    """
    value = _host_value(a_w)
    labels = []
    last = len(_CLASS_RANGES) - 1
    for i, (label, (low, high)) in enumerate(zip(COMFORT_CLASSES, _CLASS_RANGES)):
        above_low = value > low if i == last else value >= low
        below_high = value < high if i == 0 else value <= high
        if above_low and below_high:
            labels.append(label)
    return tuple(labels)
