"""Road inputs: the vertical road heights that excite the four wheels.

A road is a PyTree (an [`equinox.Module`][]) that maps a distance travelled along the road to the
heights of its left and right wheel tracks. Everything that describes the road's geometry or
roughness level (heights, lengths, positions, PSD level, coherence parameter) is a dynamic array
field, so a road can be swept with `jax.vmap`, compiled with `jax.jit` and differentiated with
`jax.grad` / `equinox.filter_grad` like any other parameter of the design problem. Only structural
choices that fix array shapes or code paths (the number of FFT points, the track-coherence model)
are static fields.

**Conventions used throughout the module.**

- Units are SI: distances and heights in m, speeds in m/s, times in s, spatial frequencies in
  cycles/m, one-sided displacement PSDs in m³ (= m² per cycle/m).
- `s` (m) is the distance travelled along the road. At time `t` the front axle is at `s = v·t` and
  the rear axle at `s = v·t − wheelbase`, so the rear axle sees the front axle's road
  `wheelbase / v` seconds later.
- `Road.profile(s)` returns an array of shape `s.shape + (2,)`: index 0 is the left track, index 1
  the right track.
- Heights are measured from the level road on which the vehicle is in static equilibrium: the road
  is flat (height 0) wherever a feature does not define it.
- **Every road enters from flat ground.** The vehicle starts at rest and in equilibrium with its
  front axle at `s = 0` and its rear axle at `s = −wheelbase`, so every road is flat (height 0)
  for `s ≤ 0` and continuous there: steps and humps begin at `start ≥ 0`, a random road is
  faded in over its run-in ([`RUN_IN`][], a half-cosine), and a sampled or measured profile is
  taken relative to its first point ahead of the vehicle ([`SampledProfile`][]). No ride begins
  with a jump in wheel heights.
- Wheel quantities are ordered FL, FR, RL, RR (front left = left track under the front axle).

**Roads provided.**

- [`Step`][]: a full-width (ideal or ramped) step.
- [`WattHump`][]: the UK round-top (Watt) speed hump, a circular arc.
- [`ISO8608`][]: a random road with an ISO 8608 displacement PSD over the standard's band, the
  two wheel tracks coherent as on an isotropic surface, realized as a seeded sum of sinusoids
  and evaluated by an inverse FFT plus linear interpolation.
- [`SampledProfile`][]: a measured or precomputed profile (e.g. from [`load_profile_csv`][]).

[`wheel_inputs`][] turns a road, a speed and a wheelbase into the `(len(t), 4)` wheel inputs the
vehicle model needs, and [`parse_road`][] builds a road from a short text specification (for the
command line).

**Validation.** Constructors check their values on the host and raise `ValueError` naming the
field and the allowed range, but only when the values are concrete: inside `jax.jit`, `jax.vmap` or
`jax.grad` the fields are tracers and the checks are skipped, so no Python control flow ever
depends on a traced value. Gradients are kept finite everywhere (the "double where" trick guards
every `sqrt` and division that is only valid on part of the domain).
"""

from __future__ import annotations

import abc
import inspect
import math
import os
from typing import Union

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from . import _checks as C
from . import _xla
from . import params as P

__all__ = [
    "Road",
    "Step",
    "WattHump",
    "ISO8608",
    "SampledProfile",
    "ISO8608_N0",
    "ISO8608_BAND",
    "ISO8608_CLASS_LEVELS",
    "RUN_IN",
    "iso8608_class_level",
    "isotropic_coherence",
    "run_in_window",
    "load_profile_csv",
    "wheel_inputs",
    "with_track",
    "parse_road",
]

# ---------------------------------------------------------------------------------------------
# Helpers (host-side validation that skips tracers, float conversion)
# ---------------------------------------------------------------------------------------------


def _as_float(x) -> Array:
    """Convert to a JAX array of a floating dtype (integers become the default float dtype)."""
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.inexact):
        x = x.astype(jnp.result_type(float))
    return x


def _concrete(x):
    """The value of `x` as a NumPy array, or `None` when it is a JAX tracer (no check possible)."""
    return None if C.is_traced(x) else np.asarray(x)


_fmt = C.fmt

_ON_FLAT = ("(The vehicle starts at rest on flat ground with its front axle at s = 0 m and its "
            "rear axle behind it: a road feature begins at s >= 0.)")

RUN_IN = 20.0
"""Default run-in of a random road (m): the distance over which [`ISO8608`][] fades its heights in
from the flat ground the vehicle starts on (a half-cosine, [`run_in_window`][]). 20 m is the
distance a driver covers in 0.65 s at 110 km/h and in 1.2 s at 60 km/h: longer than the body's
bounce period (about 0.8 s), so the fade itself excites the vehicle less than the road does, and
short against a ride of several seconds. The run-in is part of the ride and of its metrics: there
is no settling time, for any road."""


def run_in_window(u: ArrayLike, run_in: ArrayLike) -> Array:
    """The half-cosine fade-in `w(u)`: 0 for `u ≤ 0`, `(1 − cos(π u / run_in)) / 2` for
    `0 < u < run_in`, 1 for `u ≥ run_in`.

    Continuous with a continuous slope at both ends, so a profile multiplied by it starts from
    height 0 and slope 0. Differentiable with respect to `u` and `run_in` (m, `> 0`).
    """
    u = _as_float(u)
    run_in = _as_float(run_in)
    r = jnp.clip(u / run_in, 0.0, 1.0)
    return 0.5 - 0.5 * jnp.cos(jnp.pi * r)


def _check(owner: str, name: str, value, rule: C.Range, unit: str, fix: str = "") -> None:
    """`ambujax._checks.check_range` of the field ``owner.name``: the one message format (field,
    value, allowed range with its unit, fix); tracers are skipped."""
    C.check_range(f"{owner}.{name}", value, rule, unit, fix)


# ---------------------------------------------------------------------------------------------
# Abstract road
# ---------------------------------------------------------------------------------------------


class Road(eqx.Module):
    """Abstract road: heights of the left and right wheel tracks as a function of distance.

    Subclasses implement [`Road.profile`][]. Roads are PyTrees; their physical parameters are
    dynamic array leaves, so a road can be an argument of jitted, vmapped or differentiated code.
    """

    @abc.abstractmethod
    def profile(self, s: ArrayLike) -> Array:
        """Road heights under the two wheel tracks.

        **Arguments:**

        - `s`: distances travelled along the road (m), any shape. Negative values are allowed
          (the rear axle starts behind the origin).

        **Returns:** an array of shape `s.shape + (2,)`: the heights (m) of the left (`[..., 0]`)
        and right (`[..., 1]`) tracks at `s`.
        """
        raise NotImplementedError


# ---------------------------------------------------------------------------------------------
# Step
# ---------------------------------------------------------------------------------------------


class Step(Road):
    """A full-width step of `height` beginning at `start`, the same on both tracks.

    With `ramp = 0` it is an ideal step: `z = 0` for `s < start` and `z = height` for
    `s ≥ start`. With `ramp > 0` the height rises linearly from 0 at `s = start` to `height` at
    `s = start + ramp` (so it is `height / 2` at `start + ramp / 2`).

    A real tyre does not follow an ideal step: it envelops the edge over roughly its contact
    length, so a ramp of about 0.1 m is a more realistic input (and avoids the infinite road
    velocity of the ideal step). The ideal step is the default because it is the classical test
    input; its derivative with respect to `start` is zero almost everywhere, whereas the ramped
    step is differentiable with respect to `height`, `start` and `ramp`.

    **Arguments:**

    - `height`: step height (m). Negative values (a step down) are allowed. Default 0.05 m.
    - `start`: distance at which the step begins (m), `≥ 0` (`> 0` for an ideal step): the
      vehicle starts on flat ground. Default 1.0 m.
    - `ramp`: length of the linear ramp (m), `≥ 0`; 0 gives an ideal step. Default 0.
    """

    height: Array = eqx.field(default=0.05, converter=_as_float)
    start: Array = eqx.field(default=1.0, converter=_as_float)
    ramp: Array = eqx.field(default=0.0, converter=_as_float)

    def __check_init__(self):
        _check("Step", "height", self.height, C.FINITE, "m")
        _check("Step", "start", self.start, C.NONNEGATIVE, "m", _ON_FLAT)
        _check("Step", "ramp", self.ramp, C.NONNEGATIVE, "m", "(0 gives an ideal step.)")
        start, ramp = _concrete(self.start), _concrete(self.ramp)
        if start is not None and ramp is not None and np.any((start == 0) & (ramp == 0)):
            raise ValueError(
                "Step.start = 0 m with ramp = 0 m would put the front wheels on top of an ideal "
                "step at t = 0 (a jump in wheel heights); give start > 0 m or a ramp > 0 m.")

    def profile(self, s: ArrayLike) -> Array:
        s = _as_float(s)
        x = s - self.start
        has_ramp = self.ramp > 0
        # Double where: never divide by a zero ramp, even on the branch that is discarded.
        safe_ramp = jnp.where(has_ramp, self.ramp, 1.0)
        frac = jnp.where(has_ramp, jnp.clip(x / safe_ramp, 0.0, 1.0), jnp.where(x >= 0, 1.0, 0.0))
        z = self.height * frac
        return jnp.stack([z, z], axis=-1)


# ---------------------------------------------------------------------------------------------
# Watt hump
# ---------------------------------------------------------------------------------------------


class WattHump(Road):
    """The UK round-top ("Watt") road hump: a circular arc across the full road width.

    With `x = s − start` the height is

    `z(x) = sqrt(R² − (x − L/2)²) − (R − h)` for `0 ≤ x ≤ L`, and `z = 0` outside,

    where `L = length`, `h = height` and `R = (L²/4 + h²) / (2h)` is the radius of the arc through
    the two ends and the crest (R = 17.16 m for the standard 3.7 m × 0.1 m hump). The profile is
    continuous, peaks at `h` at `x = L/2`, and has a slope discontinuity at both ends.

    It is evaluated in the algebraically equal form `z = h − c·u² / (1 + sqrt(1 − c²u²))` with
    `u = x − L/2` and curvature `c = 1/R = 2h / (L²/4 + h²)`, which avoids cancellation, is finite
    at `h = 0` (a flat road) and whose gradients with respect to `length`, `height` and `start` are
    finite everywhere (the square root is guarded outside the support).

    **Arguments:**

    - `length`: hump length along the road (m), `> 0`. Default 3.7 m.
    - `height`: crest height (m), `0 ≤ height ≤ length/2` (a circular segment through both ends
      cannot be higher than a half circle). Default 0.1 m.
    - `start`: distance at which the hump begins (m), `≥ 0`: the vehicle starts on flat ground.
      Default 1.0 m.
    """

    length: Array = eqx.field(default=3.7, converter=_as_float)
    height: Array = eqx.field(default=0.1, converter=_as_float)
    start: Array = eqx.field(default=1.0, converter=_as_float)

    def __check_init__(self):
        _check("WattHump", "length", self.length, C.POSITIVE, "m")
        _check("WattHump", "start", self.start, C.NONNEGATIVE, "m", _ON_FLAT)
        _check("WattHump", "height", self.height, C.NONNEGATIVE, "m")
        length = _concrete(self.length)
        height = _concrete(self.height)
        if length is not None and height is not None and not np.all(height <= length / 2):
            raise ValueError(
                f"WattHump.height must be <= length/2 = {_fmt(length / 2)} m for a circular-arc "
                f"hump (got {_fmt(height)} m); reduce height or increase length."
            )

    @property
    def radius(self) -> Array:
        """Radius of the arc `R = (L²/4 + h²) / (2h)` (m); infinite for `height = 0`."""
        return (self.length**2 / 4 + self.height**2) / (2 * self.height)

    def profile(self, s: ArrayLike) -> Array:
        s = _as_float(s)
        x = s - self.start
        half = self.length / 2
        u = x - half
        curvature = 2 * self.height / (half**2 + self.height**2)
        inside = (x > 0) & (x < self.length)  # open: exactly 0 at both ends, not rounding
        arg = 1 - (curvature * u) ** 2
        # Double where: outside the support arg may be negative; feed sqrt a harmless value there
        # so that neither the value nor the gradient of the discarded branch is NaN.
        safe_arg = jnp.where(inside, jnp.maximum(arg, 0.0), 1.0)
        z_arc = self.height - curvature * u**2 / (1 + jnp.sqrt(safe_arg))
        z = jnp.where(inside, z_arc, 0.0)
        return jnp.stack([z, z], axis=-1)


# ---------------------------------------------------------------------------------------------
# Sampled profile and CSV loading
# ---------------------------------------------------------------------------------------------


class SampledProfile(Road):
    """A road given by samples, linearly interpolated, entered from flat ground.

    Between samples the heights are linearly interpolated (per track), and the last value is
    held beyond `x[-1]`. The ridden road is the profile **relative to its first point ahead of
    the vehicle**, `s0 = max(x[0], 0)`: `z(s) − z(s0)` per track for `s ≥ s0`, and flat (0) for
    `s < s0`, where the vehicle stands at rest (samples at `x < 0` lie behind its start and are
    not ridden). So a measured profile, which is generally not at height 0 where it begins,
    never starts a ride with a step of its initial height, and its shape is kept as measured:
    the constant offset of each track that is taken away moves the vehicle as a rigid body (a
    cross slope) and deflects no spring. A profile that starts in mid-slope still starts with a
    kink (a change of slope, not of height) at `s0`.

    Both `x` and `z` are dynamic leaves: the profile is differentiable with respect to the sample
    heights (and positions) and with respect to `s`.

    **Arguments:**

    - `x`: `(N,)` strictly increasing sample positions along the road (m), `N ≥ 2`.
    - `z`: `(N, 2)` heights (m) of the left and right tracks at `x`; an `(N,)` array means both
      tracks are equal.
    """

    x: Array
    z: Array

    def __init__(self, x: ArrayLike, z: ArrayLike):
        x = _as_float(x)
        z = _as_float(z)
        if z.ndim == 1:
            z = jnp.stack([z, z], axis=-1)
        self.x = x
        self.z = z

    def __check_init__(self):
        if self.x.ndim != 1 or self.x.shape[0] < 2:
            raise ValueError(
                f"SampledProfile.x must be a 1-D array of at least 2 positions (m) "
                f"(got shape {self.x.shape})."
            )
        if self.z.shape != (self.x.shape[0], 2):
            raise ValueError(
                f"SampledProfile.z must have shape (N, 2) = ({self.x.shape[0]}, 2) (left, right "
                f"track heights in m) or (N,) (got shape {self.z.shape})."
            )
        _check("SampledProfile", "x", self.x, C.FINITE, "m")
        _check("SampledProfile", "z", self.z, C.FINITE, "m")
        xv = _concrete(self.x)
        if xv is not None:
            bad = np.nonzero(np.diff(xv) <= 0)[0]
            if bad.size:
                i = int(bad[0])
                raise ValueError(
                    f"SampledProfile.x must be strictly increasing, but x[{i + 1}] = "
                    f"{float(xv[i + 1])!r} <= x[{i}] = {float(xv[i])!r}; sort the samples and "
                    f"remove duplicate positions."
                )

    def profile(self, s: ArrayLike) -> Array:
        s = _as_float(s)
        s0 = jnp.maximum(self.x[0], 0.0)
        # jnp.interp holds fp[-1] to the right: the documented policy.
        z = jnp.stack([jnp.interp(s, self.x, self.z[:, i]) for i in range(2)], axis=-1)
        z0 = jnp.stack([jnp.interp(s0, self.x, self.z[:, i]) for i in range(2)], axis=-1)
        return jnp.where((s >= s0)[..., None], z - z0.reshape((1,) * s.ndim + (2,)), 0.0)


_CSV_HEADER_3 = ["x", "z_left", "z_right"]
_CSV_HEADER_2 = ["x", "z"]
_CSV_FORMS = "'x,z_left,z_right' (heights of the left and right tracks) or 'x,z' (both tracks)"


class Composite(Road):
    """The sum of several roads, e.g. two humps in a row or a hump on a random road.

    **Arguments:** `roads`, a tuple of `Road`s whose profiles add up.
    """

    roads: tuple

    def __check_init__(self):
        if not isinstance(self.roads, tuple) or not self.roads:
            raise ValueError("Composite.roads must be a non-empty tuple of Road objects.")
        for i, r in enumerate(self.roads):
            if not isinstance(r, Road):
                raise ValueError(f"Composite.roads[{i}] is a {type(r).__name__}, not a Road.")

    def profile(self, s: ArrayLike) -> Array:
        return sum(r.profile(s) for r in self.roads)


def load_profile_csv(path: Union[str, os.PathLike]) -> SampledProfile:
    """Load a road profile from a CSV file.

    The first non-blank line (lines starting with `#` are comments and are skipped anywhere) must
    be the header `x,z_left,z_right` or `x,z` (case and surrounding spaces ignored); every
    following line holds one sample: the position `x` (m, strictly increasing) and the heights
    (m) of the left and right tracks, or one height used for both tracks. The ridden road is
    the profile relative to its first point ahead of the vehicle, flat before it, and holds its
    last value beyond its end (see [`SampledProfile`][]).

    **Arguments:**

    - `path`: the CSV file.

    **Returns:** a [`SampledProfile`][].

    **Raises:** `ValueError`, naming the file, the line (and column) and what to change, for an
    unrecognised header (missing, extra or misordered columns), a row with the wrong number of
    values, a non-numeric or non-finite (NaN, inf) value, `x` not strictly increasing, or fewer
    than 2 data rows; and for a file that does not exist or cannot be read as text.
    """
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8-sig", newline="") as f:
            lines = f.read().splitlines()
    except FileNotFoundError:
        raise ValueError(f"road profile {path!r} does not exist; give the path of a CSV file "
                         "with the header x,z_left,z_right (m).") from None
    except (IsADirectoryError, UnicodeDecodeError, PermissionError) as e:
        raise ValueError(f"road profile {path!r} cannot be read as a CSV text file ({e}).") \
            from None
    rows = [
        (lineno, line)
        for lineno, line in enumerate(lines, start=1)
        if line.strip() and not line.lstrip().startswith("#")
    ]
    if not rows:
        raise ValueError(
            f"{path}: the file has no header and no data; expected a header line {_CSV_FORMS} "
            f"followed by at least 2 data rows (m)."
        )
    header_line, header = rows[0]
    names = [c.strip().lower() for c in header.split(",")]
    if names == _CSV_HEADER_3 or names == _CSV_HEADER_2:
        columns = names
    else:
        problems = []
        try:
            [float(c) for c in names]
            problems.append("it looks like data, not a header; add a header line")
        except ValueError:
            expected = _CSV_HEADER_2 if "z" in names else _CSV_HEADER_3
            missing = [c for c in expected if c not in names]
            extra = [c for c in names if c not in expected]
            if missing:
                problems.append("missing column(s) " + ", ".join(repr(c) for c in missing))
            if extra:
                problems.append("unexpected extra column(s) " + ", ".join(repr(c) for c in extra))
            if not missing and not extra:
                order = ",".join(expected)
                problems.append(f"columns must appear exactly once, in the order {order}")
        raise ValueError(
            f"{path}: line {header_line}: header {header.strip()!r} is not recognised "
            f"({'; '.join(problems)}); the header must be {_CSV_FORMS}."
        )
    ncol = len(columns)
    data = []
    data_lines = []
    for lineno, line in rows[1:]:
        fields = line.split(",")
        if len(fields) != ncol:
            raise ValueError(
                f"{path}: line {lineno}: expected {ncol} comma-separated values "
                f"({','.join(columns)}) but found {len(fields)}; make every row match the header."
            )
        values = []
        for col, (name, text) in enumerate(zip(columns, fields), start=1):
            try:
                value = float(text)
            except ValueError:
                raise ValueError(
                    f"{path}: line {lineno}, column {col} ({name!r}): {text.strip()!r} is not a "
                    f"number; write a decimal number in metres (e.g. 0.012)."
                ) from None
            if not math.isfinite(value):
                raise ValueError(
                    f"{path}: line {lineno}, column {col} ({name!r}): value {text.strip()!r} is "
                    f"not finite (NaN or infinity); replace it with a measured value in metres or "
                    f"remove the row."
                )
            values.append(value)
        data.append(values)
        data_lines.append(lineno)
    if len(data) < 2:
        raise ValueError(
            f"{path}: found {len(data)} data row(s) after the header; a profile needs at least 2 "
            f"rows with strictly increasing x (m)."
        )
    arr = np.asarray(data, dtype=float)
    x = arr[:, 0]
    for i in range(1, len(x)):
        if not x[i] > x[i - 1]:
            raise ValueError(
                f"{path}: line {data_lines[i]}, column 1 ('x'): x = {float(x[i])!r} is not "
                f"greater than x = {float(x[i - 1])!r} on line {data_lines[i - 1]}; x (m) must be "
                f"strictly increasing (sort the rows and remove duplicate positions)."
            )
    z = arr[:, 1:] if ncol == 3 else arr[:, 1]
    return SampledProfile(x, z)


# ---------------------------------------------------------------------------------------------
# ISO 8608 random road
# ---------------------------------------------------------------------------------------------

ISO8608_N0 = 0.1
"""Reference spatial frequency of ISO 8608, `n0 = 0.1` cycles/m."""

ISO8608_CLASS_LEVELS = {
    "A": 16e-6,
    "B": 64e-6,
    "C": 256e-6,
    "D": 1024e-6,
    "E": 4096e-6,
    "F": 16384e-6,
    "G": 65536e-6,
    "H": 262144e-6,
}
"""ISO 8608 road classes: geometric mean of `G_d(n0)` (m³) for each class (not the upper limit)."""


def iso8608_class_level(road_class: str) -> float:
    """The ISO 8608 class level `G_d(n0)` (m³), the geometric mean of the class.

    **Arguments:**

    - `road_class`: one of `"A"` … `"H"` (case-insensitive).

    **Returns:** `G_d(n0)` in m³ (e.g. 256e-6 for class C).

    **Raises:** `ValueError` naming the valid classes for anything else.
    """
    key = road_class.strip().upper() if isinstance(road_class, str) else None
    if key not in ISO8608_CLASS_LEVELS:
        raise ValueError(
            f"unknown ISO 8608 road class {road_class!r}; valid classes are "
            f"{', '.join(ISO8608_CLASS_LEVELS)}."
        )
    return ISO8608_CLASS_LEVELS[key]


ISO8608_BAND = (0.011, 2.83)
"""The spatial-frequency band of ISO 8608's classification, 0.011–2.83 cycles/m (wavelengths of
91 m down to 0.35 m): the default band of [`ISO8608`][]. Waves longer than 91 m are grades the
vehicle follows as a rigid body; waves shorter than 0.35 m are about as short as a tyre's contact
patch (0.15–0.25 m for this vehicle's tyres), which envelops them, so a point contact is an
adequate tyre model inside the band."""

_TRACK = P.field_info("geometry.c1")["default"] + P.field_info("geometry.d1")["default"]
"""The default vehicle's track (m), c1 + d1 of `ambujax.params.Geometry`: the default wheel-path
separation of a random road."""

_COHERENCE_MODELS = ("isotropic", "independent", "identical")
_COHERENCE_NODES = 256  # frequencies at which a realization evaluates the coherence
_QUADRATURE = 32  # points of the trapezoid rule for K_nu (relative error below 1e-9 for w ≤ 3)


def _log_isotropic_coherence(n: Array, track: Array, waviness: Array) -> Array:
    """`log γ(n)` of [`isotropic_coherence`][], with `γ = 1` (log 0) where `n·track = 0`."""
    nu = waviness / 2
    x = 2 * jnp.pi * n * track
    positive = x > 0
    xs = jnp.where(positive, x, 1.0)  # double where: no log(0) on the discarded branch
    # exp(x) K_nu(x) = ∫_0^∞ exp(−x (cosh t − 1)) cosh(nu t) dt, cut where the integrand has fallen
    # by e^-60, by the trapezoid rule: the integrand is entire and decays doubly exponentially,
    # so the rule converges geometrically in the number of points.
    t_max = jnp.arccosh(1 + 60 / xs)
    nodes = jnp.linspace(0.0, 1.0, _QUADRATURE).reshape((1,) * xs.ndim + (_QUADRATURE,))
    t = t_max[..., None] * nodes
    f = jnp.exp(-xs[..., None] * (jnp.cosh(t) - 1)) * jnp.cosh(nu * t)
    h = t_max / (_QUADRATURE - 1)
    scaled_k = h * (f.sum(-1) - 0.5 * (f[..., 0] + f[..., -1]))
    log_g = ((1 - nu) * jnp.log(2.0) - jax.scipy.special.gammaln(nu) + nu * jnp.log(xs)
             + jnp.log(scaled_k) - xs)
    return jnp.where(positive, jnp.minimum(log_g, 0.0), 0.0)


def isotropic_coherence(n: ArrayLike, track: ArrayLike, waviness: ArrayLike = 2.0) -> Array:
    """The coherence of two parallel wheel tracks `track` apart on an isotropic road surface.

    A homogeneous, isotropic random surface whose profile along any line has the one-sided PSD
    `G(n) ∝ n^(−w)` has the cross-spectrum `G_LR(n) = γ(n)·G(n)` between two parallel lines a
    distance `B` apart, with the real coherence function

    `γ(n) = (2^(1−ν) / Γ(ν)) · x^ν · K_ν(x)`,  `x = 2π n B`,  `ν = w / 2`

    (`K_ν` the modified Bessel function of the second kind; for ISO 8608's `w = 2`,
    `γ = x·K_1(x)`). This is the isotropic model of Dodds & Robson, "The description of road
    surface roughness", J. Sound Vib. 31 (1973) 175–183, in the closed form given by Bogsjö,
    "Coherence of road roughness in left and right wheel-path", Vehicle System Dynamics 46 suppl.
    (2008) 599–609. `γ → 1` for wavelengths much longer than the track (the road tilts as a
    whole), and decays exponentially for wavelengths shorter than it; at `B = 1.43 m` it is 0.99 at
    0.011 cycles/m, 0.65 at 0.1 and 0.03 at 0.5. The magnitude-squared coherence that
    `scipy.signal.coherence` estimates is `γ²`.

    **Arguments:** `n` spatial frequencies (cycles/m, `≥ 0`), `track` the separation `B` (m),
    `waviness` the PSD exponent `w` (`> 0`). Differentiable in all three.

    **Returns:** `γ(n)`, dimensionless, in `(0, 1]` (1 at `n·B = 0`).
    """
    n, track, waviness = (_as_float(v) for v in (n, track, waviness))
    return jnp.exp(_log_isotropic_coherence(n, track, waviness))


class ISO8608(Road):
    """A random road with the ISO 8608 displacement PSD, seeded and reproducible.

    **PSD and normalization.** The one-sided displacement PSD of each track is

    `G_d(n) = G_d(n0) · (n / n0)^(−w)`,  `n0 = 0.1` cycles/m,

    with `G_d(n0)` in m³ (m² per cycle/m) and waviness `w` (2 in ISO 8608). "One-sided" means
    that the variance of the profile is the integral of `G_d` over positive frequencies only.

    **Realization.** The stationary profile is periodic with period `length = L` and is the sum of
    sinusoids at the harmonics `n_k = k / L`, `Δn = 1/L`:

    `z(s) = Σ_k A_k cos(2π n_k s + φ_k)`,  `A_k = sqrt(2 · G_d(n_k) · Δn)`,

    over all harmonics with `n_min ≤ n_k ≤ n_max` (inclusive; by default ISO 8608's band
    [`ISO8608_BAND`][], 0.011–2.83 cycles/m; `n_min = None` means `1/L`, the first harmonic; the
    constant term is never included), with phases `φ_k` uniform on `[0, 2π)` drawn from
    `jax.random` with the integer `seed`. Each sinusoid has variance `A_k² / 2`, so the profile
    variance is exactly `Σ_k G_d(n_k) Δn` (the Riemann sum of the PSD over the band), and a
    periodogram over whole periods of [`ISO8608.grid`][] recovers `G_d(n_k)` exactly at every
    harmonic.

    **Entering the road.** The ridden road is the stationary profile faded in from flat ground:
    `profile(s) = w(s)·z(s)` with the half-cosine [`run_in_window`][] over `run_in` metres
    (default [`RUN_IN`][], 20 m), applied at the grid points, and 0 for `s ≤ 0`. Without it the vehicle, at rest and in
    equilibrium at height 0, would meet at `t = 0` the sum of all the road's waves under each
    wheel: a step of several centimetres (on class C, 1.5 cm r.m.s. per wheel over the standard
    band, 7 cm over a band down to 1/2048 cycles/m) that no road has. Spectral properties hold
    for the stationary part `s ≥ run_in`.

    **Evaluation.** `profile(s)` evaluates the sum with an inverse real FFT onto `n_points`
    equally spaced points over one period (spacing `Δx = L / n_points`; exact there), then
    interpolates linearly between grid points with periodic wrap-around for `s > L`. Linear
    interpolation passes a component at `n` with amplitude gain of about `sinc²(n·Δx)`: for the
    defaults (`Δx` = 3.1 cm) ≥ 0.975 up to 2.83 cycles/m. Harmonics must lie below the grid's
    Nyquist frequency, `n_max < n_points / (2L)`.

    **Cost and caching.** Each call to `profile` draws up to `3·(n_points/2 + 1)` random numbers,
    evaluates the track coherence at 256 frequencies (interpolated in between) and performs one
    inverse FFT of `n_points` points, plus O(1) work per query point. Evaluate whole time vectors at once
    ([`wheel_inputs`][] does), not point by point inside a `lax.scan`. To compute the grid once,
    use [`ISO8608.realize`][] (a [`SampledProfile`][] over one period) or [`ISO8608.grid`][];
    these no longer carry gradients with respect to `g_d_n0` if computed outside the
    differentiated function.

    **Two tracks.** `coherence` selects the relation between the left and right tracks; each
    track always has the target PSD exactly (the amplitudes `A_k` are deterministic, only phases
    are random), and the left track for a given `seed` is the same in every model:

    - `"isotropic"` (default): the coherence of an isotropic road surface between wheel paths
      `track` apart, [`isotropic_coherence`][] (Dodds & Robson 1973): the long waves that carry
      most of the variance are common to both tracks, as on measured roads, and waves shorter
      than the track are nearly independent.
    - `"independent"`: independent phases (coherence 0 at every wavelength, even for waves of
      tens of metres, which measured roads share between their tracks: the tracks of a class D
      road then differ by about twice as much as isotropic ones).
    - `"identical"`: the right track equals the left track (coherence 1).
    - a number `κ ≥ 0` (m): magnitude-squared coherence `γ²(n) = exp(−κ n)`, an exponential fit
      of the kind used for measured roads.

    The isotropic and exponential models are realized by perturbing the phases: `φ_R,k = φ_L,k +
    σ_k ξ_k`, `ξ_k ~ N(0, 1)`, so that `E[exp(i(φ_L − φ_R))] = exp(−σ_k²/2) = γ(n_k)` (the
    coherence function, `σ_k² = −2 ln γ(n_k)`). Unlike mixing two independent tracks linearly,
    this keeps the right track's amplitudes, and hence its PSD, exact in every realization. `κ`
    and `track` are dynamic and differentiable (the gradient is set to 0 where `σ = 0`, where it
    is infinite).

    **Arguments:**

    - `road_class`: ISO 8608 class `"A"` … `"H"` giving `G_d(n0)` (geometric mean of the class,
      see [`iso8608_class_level`][]). Default `"C"`. Ignored if `g_d_n0` is given.
    - `g_d_n0`: `G_d(n0)` (m³), `≥ 0`, overriding `road_class`. Dynamic and differentiable.
    - `seed`: integer seed of the phases. Stored as a dynamic integer leaf, so roads can be built
      for many seeds under `jax.vmap` (`jax.grad` of a function of the whole road object needs
      `equinox.filter_grad`, which skips integer leaves). Default 0. The random numbers are
      drawn in JAX's default float dtype, so a seed gives the same road in float32 and float64
      computations of one process, but not between processes with and without `jax_enable_x64`.
    - `length`: period `L` of the profile (m), `> 0`. Default 2048 m. Dynamic; the profile is
      differentiable with respect to it except where a harmonic crosses a band limit.
    - `n_points`: number of grid points per period (static, even, ≥ 4). Default 2¹⁶.
    - `n_min`: lowest spatial frequency included (cycles/m), `> 0`, or `None` for `1/L`.
      Default 0.011 ([`ISO8608_BAND`][]).
    - `n_max`: highest spatial frequency included (cycles/m), `> n_min` and
      `< n_points / (2L)`. Default 2.83 ([`ISO8608_BAND`][]).
    - `waviness`: exponent `w` (dimensionless, `> 0`). Default 2.
    - `coherence`: `"isotropic"` (default), `"independent"`, `"identical"`, or `κ ≥ 0` in m.
    - `track`: the separation of the two wheel paths (m), `> 0`, for the isotropic model. Default
      the default vehicle's track, 1.426 m; give your vehicle's (`params.geometry.track`).
    - `run_in`: the fade-in distance (m), `> 0`. Default [`RUN_IN`][].

    The dynamic fields are scalars; build many roads with `jax.vmap` (e.g. over `seed` or
    `g_d_n0`) rather than passing arrays of values.
    """

    g_d_n0: Array
    seed: Array
    length: Array
    n_min: Array | None
    n_max: Array
    waviness: Array
    kappa: Array | None
    track: Array
    run_in: Array
    n_points: int = eqx.field(static=True)
    coherence_model: str = eqx.field(static=True)

    def __init__(
        self,
        road_class: str | None = "C",
        g_d_n0: ArrayLike | None = None,
        seed: ArrayLike = 0,
        length: ArrayLike = 2048.0,
        n_points: int = 2**16,
        n_min: ArrayLike | None = ISO8608_BAND[0],
        n_max: ArrayLike = ISO8608_BAND[1],
        waviness: ArrayLike = 2.0,
        coherence: str | ArrayLike = "isotropic",
        track: ArrayLike = _TRACK,
        run_in: ArrayLike = RUN_IN,
    ):
        if g_d_n0 is None:
            if road_class is None:
                raise ValueError("ISO8608: give either road_class ('A' ... 'H') or g_d_n0 (m³).")
            g_d_n0 = iso8608_class_level(road_class)
        self.g_d_n0 = _as_float(g_d_n0)
        seed = jnp.asarray(seed)
        if not jnp.issubdtype(seed.dtype, jnp.integer):
            raise ValueError(f"ISO8608.seed must be an integer (got dtype {seed.dtype}).")
        self.seed = seed
        self.length = _as_float(length)
        if isinstance(n_points, bool) or not isinstance(n_points, (int, np.integer)):
            raise ValueError(f"ISO8608.n_points must be a Python int (static), got {n_points!r}.")
        if n_points < 4 or n_points % 2:
            raise ValueError(f"ISO8608.n_points must be an even integer >= 4 (got {n_points}).")
        self.n_points = int(n_points)
        self.n_min = None if n_min is None else _as_float(n_min)
        self.n_max = _as_float(n_max)
        self.waviness = _as_float(waviness)
        self.track = _as_float(track)
        self.run_in = _as_float(run_in)
        if isinstance(coherence, str):
            if coherence not in _COHERENCE_MODELS:
                raise ValueError(
                    f"ISO8608.coherence must be 'isotropic', 'independent', 'identical' or a "
                    f"number kappa >= 0 (m) for a coherence exp(-kappa*n) (got {coherence!r})."
                )
            self.coherence_model = coherence
            self.kappa = None
        else:
            self.coherence_model = "exponential"
            self.kappa = _as_float(coherence)

    def __check_init__(self):
        _check("ISO8608", "g_d_n0", self.g_d_n0, C.NONNEGATIVE, "m³")
        _check("ISO8608", "length", self.length, C.POSITIVE, "m")
        _check("ISO8608", "n_max", self.n_max, C.POSITIVE, "cycles/m")
        _check("ISO8608", "waviness", self.waviness, C.POSITIVE, "-", "(ISO 8608: 2.)")
        _check("ISO8608", "track", self.track, C.POSITIVE, "m",
               "(the separation of the wheel paths: the vehicle's track.)")
        _check("ISO8608", "run_in", self.run_in, C.POSITIVE, "m",
               f"(the distance over which the road fades in from flat ground; default {RUN_IN:g} "
               "m.)")
        if self.n_min is not None:
            _check("ISO8608", "n_min", self.n_min, C.POSITIVE, "cycles/m")
        if self.kappa is not None:
            _check("ISO8608", "coherence", self.kappa, C.NONNEGATIVE, "m")
        length = _concrete(self.length)
        n_max = _concrete(self.n_max)
        n_min = _concrete(self.n_min) if self.n_min is not None else None
        if n_min is None and length is not None:
            n_min = 1 / length
        if n_min is not None and n_max is not None and not np.all(n_max > n_min):
            raise ValueError(
                f"ISO8608.n_max must be > n_min = {_fmt(np.asarray(n_min))} cycles/m "
                f"(got n_max = {_fmt(n_max)}); n_min = None means 1/length."
            )
        if length is not None and n_max is not None:
            nyquist = self.n_points / (2 * length)
            if not np.all(n_max < nyquist):
                needed = 2 ** int(np.ceil(np.log2(np.max(2 * n_max * length) + 1)))
                raise ValueError(
                    f"ISO8608.n_max = {_fmt(n_max)} cycles/m must be below the grid's Nyquist "
                    f"frequency n_points/(2*length) = {_fmt(np.asarray(nyquist))} cycles/m; use "
                    f"n_points >= {needed}, or a smaller n_max or length."
                )

    @property
    def coherence(self) -> str | Array:
        """The track-coherence setting: `"isotropic"`, `"independent"`, `"identical"` or `κ`
        (m)."""
        return self.kappa if self.coherence_model == "exponential" else self.coherence_model

    def psd(self, n: ArrayLike) -> Array:
        """The target one-sided PSD `G_d(n) = G_d(n0)·(n/n0)^(−w)` (m³) at `n` (cycles/m, > 0).

        (This is the model, without the band limits `n_min`, `n_max`.)
        """
        n = _as_float(n)
        return self.g_d_n0 * (n / ISO8608_N0) ** (-self.waviness)

    def track_coherence(self, n: ArrayLike) -> Array:
        """The model's coherence function `γ(n)` between the tracks (real, dimensionless; the
        magnitude-squared coherence is `γ²`) at `n` (cycles/m)."""
        n = _as_float(n)
        if self.coherence_model == "isotropic":
            return isotropic_coherence(n, self.track, self.waviness)
        if self.coherence_model == "exponential":
            return jnp.exp(-0.5 * self.kappa * n)
        return jnp.full(n.shape, 1.0 if self.coherence_model == "identical" else 0.0, n.dtype)

    def grid(self) -> tuple[Array, Array]:
        """The stationary profile (without the run-in) on its grid over one period.

        Compiled once per grid size and coherence model (`equinox.filter_jit`; inside an outer
        `jax.jit` it is simply inlined), so that eager use is fast too.

        **Returns:** `(x, z)`: `x` of shape `(n_points,)`, the positions `k·L/n_points` (m), and
        `z` of shape `(n_points, 2)`, the exact heights (m) of the left and right tracks there.
        """
        return _iso8608_grid(self)

    def _grid(self) -> tuple[Array, Array]:
        n = self.n_points
        k = jnp.arange(n // 2 + 1)
        freq = k / self.length
        tol = 1e-9  # relative tolerance of the inclusive band limits (rounding of k / L)
        mask = (k >= 1) & (k < n // 2) & (k <= self.n_max * self.length * (1 + tol))
        if self.n_min is not None:
            mask = mask & (k >= self.n_min * self.length * (1 - tol))
        # Double where: G_d is infinite at n = 0; evaluate it only on the harmonics we keep.
        safe_freq = jnp.where(mask, freq, ISO8608_N0)
        amp = jnp.sqrt(2 * self.psd(safe_freq) / self.length)
        amp = jnp.where(mask, amp, 0.0)

        key_left, key_right, key_mix = jax.random.split(jax.random.key(self.seed), 3)
        # Random numbers are drawn in the default float dtype whatever the fields' dtype, so a
        # road cast to float32 is the same realization (to rounding) as in float64.
        draw = jnp.result_type(float)
        dtype = amp.dtype
        phase_left = (2 * jnp.pi * jax.random.uniform(key_left, k.shape, draw)).astype(dtype)
        if self.coherence_model == "identical":
            phase_right = phase_left
        elif self.coherence_model == "independent":
            phase_right = 2 * jnp.pi * jax.random.uniform(key_right, k.shape, draw)
            phase_right = phase_right.astype(dtype)
        else:
            if self.coherence_model == "isotropic":
                # ln γ is smooth in ln n: evaluated at _COHERENCE_NODES log-spaced frequencies
                # over the grid's band and interpolated (absolute error of γ below 2e-4, 0.3 %
                # of γ where γ > 1e-6), not by the quadrature at each of the n/2 harmonics.
                lo, hi = jnp.log(1.0 / self.length), jnp.log(n / (2 * self.length))
                nodes = jnp.exp(jnp.linspace(lo, hi, _COHERENCE_NODES))
                log_g_nodes = _log_isotropic_coherence(nodes, self.track, self.waviness)
                # The nodes are equally spaced in ln n: each harmonic's interval by arithmetic.
                u = jnp.clip((jnp.log(safe_freq) - lo) / (hi - lo), 0.0, 1.0)
                u = u * (_COHERENCE_NODES - 1)
                i = jnp.minimum(jnp.floor(u), _COHERENCE_NODES - 2).astype(jnp.int32)
                w = u - i
                var = -2 * (log_g_nodes[i] * (1 - w) + log_g_nodes[i + 1] * w)
            else:
                var = self.kappa * freq  # −2 ln γ with γ = exp(−κ n / 2)
            positive = mask & (var > 0)
            sigma = jnp.where(positive, jnp.sqrt(jnp.where(positive, var, 1.0)), 0.0)
            xi = jax.random.normal(key_mix, k.shape, draw).astype(dtype)
            phase_right = phase_left + sigma * xi
        phases = jnp.stack([phase_left, phase_right], axis=-1)
        # irfft(X)[j] = (1/n) Σ_k X_k e^{2πi kj/n} (Hermitian); X_k = (n/2) A_k e^{iφ_k} gives
        # Σ_k A_k cos(2π k j / n + φ_k) for 0 < k < n/2.
        spectrum = (n / 2) * amp[:, None] * jnp.exp(1j * phases)
        z = jnp.fft.irfft(spectrum, n=n, axis=0)
        x = jnp.arange(n) * (self.length / n)
        return x, z

    def realize(self) -> SampledProfile:
        """The ridden profile over one period `[0, L]` as a [`SampledProfile`][] (computed once).

        The grid of [`ISO8608.grid`][] closed by its periodic end point `x = L`, faded in over
        the run-in; it equals `profile(s)` on `0 ≤ s ≤ L`. Beyond one period it follows
        `SampledProfile`'s policy (the end value held), not the periodic continuation.
        """
        x, z = self.grid()
        x = jnp.concatenate([x, self.length[None]])
        z = jnp.concatenate([z, z[:1]], axis=0)
        return SampledProfile(x, z * run_in_window(x, self.run_in)[:, None])

    def profile(self, s: ArrayLike) -> Array:
        s = _as_float(s)
        _, z_grid = self.grid()
        n = self.n_points
        u = s * (n / self.length)  # position in grid steps
        base = jnp.floor(u)
        frac = (u - base)[..., None]
        # Reduce modulo n in floating point (exact for integer-valued floats) before the cast,
        # so that large |s| cannot overflow the index type.
        i0 = jnp.mod(base, n).astype(jnp.int32)
        i1 = jnp.mod(i0 + 1, n)
        # The run-in applied at the grid points (their unwrapped positions), then interpolated:
        # the same piecewise-linear road as `realize`, 0 at and before s = 0.
        dx = self.length / n
        w0 = run_in_window(base * dx, self.run_in)[..., None]
        w1 = run_in_window((base + 1) * dx, self.run_in)[..., None]
        return z_grid[i0] * w0 * (1 - frac) + z_grid[i1] * w1 * frac


@_xla.jit
def _iso8608_grid(road: ISO8608) -> tuple[Array, Array]:
    return road._grid()


def with_track(road: Road, track: ArrayLike) -> Road:
    """`road` with the wheel-path separation of every [`ISO8608`][] in it (also inside a
    [`Composite`][]) set to `track` (m, `> 0`): the random road as a vehicle of that track meets
    it (`params.geometry.track`). Other roads are returned unchanged."""
    if isinstance(road, ISO8608):
        _check("with_track", "track", track, C.POSITIVE, "m")
        return eqx.tree_at(lambda r: r.track, road, _as_float(track))
    if isinstance(road, Composite):
        return Composite(tuple(with_track(r, track) for r in road.roads))
    return road


# ---------------------------------------------------------------------------------------------
# Wheel inputs
# ---------------------------------------------------------------------------------------------


def wheel_inputs(road: Road, speed: ArrayLike, wheelbase: ArrayLike, t: ArrayLike) -> Array:
    """Road heights under the four wheels of a vehicle driving at constant speed.

    At time `t` the front axle is at `s = speed·t` and the rear axle at `s = speed·t − wheelbase`;
    both axles run on the same two tracks, so the rear wheels see the front wheels' road
    `wheelbase / speed` later.

    **Arguments:**

    - `road`: a [`Road`][].
    - `speed`: forward speed (m/s), a scalar `> 0` (dynamic; use `jax.vmap` to sweep).
    - `wheelbase`: distance from the front to the rear axle (m), a scalar `> 0` (dynamic).
    - `t`: times (s), shape `(T,)` (any shape is accepted).

    **Returns:** an array of shape `t.shape + (4,)`: heights (m) under the wheels in the order
    FL, FR, RL, RR.
    """
    _check("wheel_inputs", "speed", speed, C.POSITIVE, "m/s")
    _check("wheel_inputs", "wheelbase", wheelbase, C.POSITIVE, "m")
    speed = _as_float(speed)
    wheelbase = _as_float(wheelbase)
    if speed.ndim or wheelbase.ndim:
        raise ValueError(
            "wheel_inputs: speed and wheelbase must be scalars (got shapes "
            f"{speed.shape} and {wheelbase.shape}); use jax.vmap to evaluate several."
        )
    t = _as_float(t)
    s_front = speed * t
    s = jnp.stack([s_front, s_front - wheelbase], axis=-1)  # (..., axle)
    z = road.profile(s)  # (..., axle, track): [[FL, FR], [RL, RR]]
    return z.reshape(t.shape + (4,))


# ---------------------------------------------------------------------------------------------
# Text specifications (command line)
# ---------------------------------------------------------------------------------------------

_SPEC_FORMS = (
    "'step', 'watt', 'iso8608:<class>' with class A-H (e.g. 'iso8608:C'), "
    "'iso8608:<class>:<seed>' (e.g. 'iso8608:C:3'), or a path ending in '.csv'"
)


def _construct(cls, spec: str, overrides: dict):
    accepted = [p for p in inspect.signature(cls).parameters]
    unknown = [k for k in overrides if k not in accepted]
    if unknown:
        raise ValueError(
            f"road {spec!r}: unknown option(s) {', '.join(unknown)} for {cls.__name__}; "
            f"accepted options are {', '.join(accepted)}."
        )
    return cls(**overrides)


def parse_road(spec: str, **overrides) -> Road:
    """Build a road from a short text specification (used by the command line).

    **Arguments:**

    - `spec`: one of `"step"` ([`Step`][]), `"watt"` ([`WattHump`][]), `"iso8608:<class>"` or
      `"iso8608:<class>:<seed>"` ([`ISO8608`][], class `A` … `H`, integer seed, default 0), or a
      path ending in `.csv` ([`load_profile_csv`][]). Keywords are case-insensitive.
    - `**overrides`: keyword arguments passed to the road's constructor (e.g. `height=0.08` for
      a step, `coherence=2.0` for ISO 8608). Not allowed for CSV files; for ISO 8608 the class
      and seed come from the spec, not from overrides.

    **Returns:** the [`Road`][].

    **Raises:** `ValueError` for an unknown spec (listing the accepted forms) or an option the
    road does not accept.
    """
    if not isinstance(spec, str):
        raise ValueError(f"road spec must be a string, one of {_SPEC_FORMS} (got {spec!r}).")
    text = spec.strip()
    low = text.lower()
    if low.endswith(".csv"):
        if overrides:
            raise ValueError(
                f"road {spec!r}: a CSV profile takes no options (got {', '.join(overrides)})."
            )
        return load_profile_csv(text)
    if low == "step":
        return _construct(Step, spec, overrides)
    if low == "watt":
        return _construct(WattHump, spec, overrides)
    parts = low.split(":")
    if parts[0] == "iso8608" and len(parts) in (2, 3):
        road_class = parts[1].strip().upper()
        iso8608_class_level(road_class)  # raises, naming the valid classes
        for key in ("road_class", "g_d_n0") + (("seed",) if len(parts) == 3 else ()):
            if key in overrides:
                raise ValueError(
                    f"road {spec!r}: option {key!r} conflicts with the spec; give the class and "
                    f"seed in the spec only."
                )
        kwargs = dict(overrides, road_class=road_class)
        if len(parts) == 3:
            try:
                kwargs["seed"] = int(parts[2])
            except ValueError:
                raise ValueError(
                    f"road {spec!r}: seed {parts[2]!r} is not an integer (e.g. 'iso8608:C:3')."
                ) from None
        return _construct(ISO8608, spec, kwargs)
    raise ValueError(f"unknown road {spec!r}; accepted forms are {_SPEC_FORMS}.")
