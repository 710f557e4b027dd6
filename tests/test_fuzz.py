"""Fuzz: a few hundred random legal vehicles from wide ranges, simulated in one vmapped batch.

Every ride must come back either as a result (status ok, every metric finite) or as a flagged
failure (status not ok, every metric NaN, a reason): never silently (an ok status with a
non-finite metric, or a failed ride with numbers). A passive vehicle with positive springs and
non-negative dampers is a stable system, so with the motors off no legal design may fail to
simulate: the stiff ones (dampers of up to 1e9 N s/m, whose poles lie far beyond 1/dt) included.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ambujax as aj
from ambujax import params as P
from ambujax import simulation as S

N_DESIGNS = 192
DURATION = 1.0  # s: the step reaches the front axle at once, the rear one at 0.79 s
SPEED = 20.0 / 3.6

# (path into Params, low, high): log-uniform, wide but legal.
RANGES = (
    ("air_spring.volume", 3e-4, 0.1),
    ("air_spring.damping", 1e-1, 1e9),
    ("suspension.k_front", 5e3, 5e5),
    ("suspension.k_rear", 5e3, 5e5),
    ("suspension.c_front", 1e1, 1e8),
    ("suspension.c_rear", 1e1, 1e8),
    ("tyres.k_front", 5e4, 2e6),
    ("tyres.k_rear", 5e4, 2e6),
    ("body.mass", 800.0, 8000.0),
    ("compartment.mass", 200.0, 4000.0),
    ("motor.peak_force", 100.0, 1e4),
)


def _batch(seed):
    """`N_DESIGNS` random vehicles (a batched Params) and their payloads."""
    rng = np.random.default_rng(seed)
    base = P.Params()
    values = {name: np.exp(rng.uniform(np.log(lo), np.log(hi), N_DESIGNS))
              for name, lo, hi in RANGES}
    g = base.geometry
    half_l, half_w = 0.45 * float(g.avi_length), 0.45 * float(g.avi_width)
    payload = (rng.uniform(0.0, P.PAYLOAD_RATING, N_DESIGNS),
               rng.uniform(-half_l, half_l, N_DESIGNS),
               rng.uniform(-half_w, half_w, N_DESIGNS))

    def one(i):
        p = base
        for name, v in values.items():
            section, field = name.split(".")
            p = eqx.tree_at(lambda q: getattr(getattr(q, section), field), p, jnp.asarray(v[i]))
        return P.with_payload(p, payload[0][i], payload[1][i], payload[2][i])

    designs = [one(i) for i in range(N_DESIGNS)]
    for d in designs:  # each one is legal on its own (concrete validation)
        P.validate(d)
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *designs)


def _classify(status, metrics):
    values = np.stack([np.asarray(v) for v in metrics.values()], axis=1)
    finite = np.all(np.isfinite(values), axis=1)
    all_nan = np.all(np.isnan(values), axis=1)
    ok = (status == S.STATUS_OK) & finite
    flagged = (status != S.STATUS_OK) & all_nan
    return ok, flagged, ~(ok | flagged)


def _run(params, controller):
    def ride(p):
        tr = aj.simulate(p, aj.Step(), controller, speed=SPEED, duration=DURATION)
        return tr.status, aj.ride_metrics(tr)

    return jax.jit(jax.vmap(ride))(params)


@pytest.fixture(scope="module")
def designs():
    return _batch(seed=20261216)


def test_passive_legal_designs_all_simulate(designs):
    status, metrics = _run(designs, aj.Passive())
    status = np.asarray(status)
    ok, flagged, silent = _classify(status, metrics)
    print(f"passive fuzz: {ok.sum()} ok, {flagged.sum()} flagged, {silent.sum()} silent; "
          f"flag reasons {sorted({S.status_word(c) for c in status[flagged]})}")
    assert silent.sum() == 0
    # Stable vehicles: nothing may fail but what the dt rule refuses (a vehicle whose own
    # fastest mode needs a finer dt), and the stiff dampers must not make any ride fail.
    assert set(status[flagged].tolist()) <= {S.STATUS_COARSE_DT}
    assert ok.sum() >= 0.9 * N_DESIGNS
    stiff = np.asarray(designs.air_spring.damping) > 1e7
    assert np.all(ok[stiff & (status != S.STATUS_COARSE_DT)])


def test_skyhook_failures_are_flagged_never_silent(designs):
    gains = jnp.asarray(np.exp(np.random.default_rng(3).uniform(np.log(1.0), np.log(1e7),
                                                                 N_DESIGNS)))

    # Without the motors' saturation a sampled skyhook of too high a gain for the compartment
    # (c dt / m beyond about 2) is unstable: those rides must come back flagged.
    def ride(p, gain):
        tr = aj.simulate(p, aj.Step(), aj.Skyhook(gain), speed=SPEED, duration=DURATION,
                         saturation=False)
        return tr.status, aj.ride_metrics(tr)

    status, metrics = jax.jit(jax.vmap(ride))(designs, gains)
    status = np.asarray(status)
    ok, flagged, silent = _classify(status, metrics)
    print(f"skyhook fuzz: {ok.sum()} ok, {flagged.sum()} flagged, {silent.sum()} silent; "
          f"flag reasons {sorted({S.status_word(c) for c in status[flagged]})}")
    assert silent.sum() == 0
    assert ok.sum() > 0 and flagged.sum() > 0  # the range holds both (the test can fail)


def _road_batch(rng, n):
    """`n` roads of one structure (a step, a Watt hump, an ISO 8608 road and a sampled profile,
    each with per-ride numbers, zero where absent): features placed up to 30 m ahead, so that
    slow rides never reach some of them, and flat or offset profiles."""
    from ambujax import road as R

    kind = rng.integers(0, 5, n)  # 0 step, 1 hump, 2 random road, 3 flat profile, 4 nothing
    start = rng.uniform(0.1, 30.0, n)
    roads = []
    for i in range(n):
        offset = rng.uniform(-0.1, 0.1, 2)
        roads.append(R.Composite((
            R.Step(height=0.05 if kind[i] == 0 else 0.0, start=float(start[i])),
            R.WattHump(height=0.1 if kind[i] == 1 else 0.0, start=float(start[i])),
            R.ISO8608(g_d_n0=256e-6 if kind[i] == 2 else 0.0, seed=int(i),
                      n_points=2**13, length=512.0),
            R.SampledProfile([0.0, 40.0], [offset, offset]))))  # flat after its first point
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *roads), kind


def _agree(status, outputs):
    """Per ride: True where the ride's status, its metrics and its limits tell one story — ok
    with every metric and margin finite, or failed with every one of them NaN."""
    values = np.stack([np.asarray(v) for k, v in outputs.items() if k != "status"], axis=1)
    ok = status == S.STATUS_OK
    return np.where(ok, np.all(np.isfinite(values), axis=1), np.all(np.isnan(values), axis=1))


def _fuzz_rides(n, seed):
    from ambujax import design as D

    rng = np.random.default_rng(seed)
    roads, kind = _road_batch(rng, n)
    speeds = jnp.asarray(np.exp(rng.uniform(np.log(0.1), np.log(30.0), n)))
    gains = jnp.asarray(np.exp(rng.uniform(np.log(1.0), np.log(1e4), n)))
    base = P.Params()

    def ride(road, speed, gain):
        tr = aj.simulate(base, road, aj.Skyhook(gain), speed=speed, duration=DURATION)
        out = D.ride_outputs(tr, base)
        return tr.status, aj.ride_status(tr), out

    batched = jax.jit(jax.vmap(ride))(roads, speeds, gains)
    concrete = [ride(jax.tree_util.tree_map(lambda x: x[i], roads), float(speeds[i]),
                     float(gains[i])) for i in range(min(n, 3))]
    return kind, np.asarray(speeds), batched, concrete


def _check_fuzz(n, seed):
    kind, speeds, (traj_status, status, outputs), concrete = _fuzz_rides(n, seed)
    traj_status, status = np.asarray(traj_status), np.asarray(status)
    out_status = np.asarray(outputs["status"])
    np.testing.assert_array_equal(out_status, status)  # one status for every pipeline
    agree = _agree(status, outputs)
    assert agree.all(), f"{(~agree).sum()} rides tell two stories: {np.flatnonzero(~agree)}"
    # Rides with nothing on the road ahead never move: flagged, not ridden.
    nothing = kind >= 3
    assert np.all(status[nothing] == S.STATUS_UNEXCITED)
    assert np.any(status == S.STATUS_OK) and np.any(status == S.STATUS_UNEXCITED)
    for i, (ts, st, out) in enumerate(concrete):  # eager, concrete values: the same verdicts
        assert int(st) == status[i] and int(out["status"]) == status[i]
        assert _agree(np.asarray([int(st)]), {k: np.asarray([v]) for k, v in out.items()})[0]


@pytest.mark.slow  # 30 s; the default suite checks the same agreement in test_simulate.py
def test_fuzz_status_metrics_and_limits_agree_200_rides():
    _check_fuzz(200, seed=35)
