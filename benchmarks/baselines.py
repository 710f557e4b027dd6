"""The baselines of the benchmarks: ambujax's closed loop written again in numpy and scipy, and
python-control for the passive (LTI) case. They live here, outside the package: ``ambujax
bench`` times ambujax alone, and the scripts of this folder (`bench_simulate.py`,
`bench_quick.py`) compare it with these, in one process.

* **scipy RK45**, MRAC (`scipy_mrac_loop`): the plant's continuous state space
  (`ambujax.model.state_space`, as numpy arrays) integrated by `scipy.integrate.solve_ivp`
  (RK45, rtol 1e-6, default atol 1e-6) over each 1 ms sample interval with the motor force held
  (zero-order hold) and the road heights interpolated linearly; the MRAC's sampled law
  (`NumpyMRAC`: reference model discretized with `scipy.linalg.expm`, P from
  `scipy.linalg.solve_continuous_lyapunov`) evaluated at every sample on the same sensor
  readings, with the same smooth motor saturation (`saturate_np`);
* **scipy RK45**, passive (`scipy_passive`): one `solve_ivp` over the whole ride;
* **python-control** `forced_response`, passive (`control_passive`): the LTI plant with the
  pelvis acceleration as output, the road sampled at 1 kHz and interpolated linearly between
  samples, as ambujax does;
* a **numpy loop** of ambujax's own discrete recurrence, passive (`numpy_recurrence`).

`compare_forward` times each against ambujax and reports, besides the ratios (baseline time /
ambujax time), every baseline's largest difference from ambujax's pelvis acceleration (and, for
the MRAC, motor force) relative to its largest |value|: a comparison of equal answers. scipy
and python-control are imported lazily; a missing one skips its baseline with a message.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

try:
    import ambujax  # noqa: F401
except ImportError:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ambujax import bench as B  # noqa: E402
from ambujax import params as P  # noqa: E402
from ambujax import use_float64  # noqa: E402

use_float64()  # ambujax's figures are float64 (import ambujax changes no JAX setting)


def _missing(name, err):
    print(f"benchmarks: {name} is not installed ({err}); skipping its baseline.", file=sys.stderr)


def _rel_diff(a, b):
    """max |a − b| / max |b| (b the reference)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = float(np.max(np.abs(b)))
    return float(np.max(np.abs(a - b)) / scale) if scale > 0 else float(np.max(np.abs(a - b)))




def saturate_np(force, peak, knee=0.8):
    """numpy copy of `ambujax.simulation.saturate`."""
    lin = knee * peak
    span = (1.0 - knee) * peak
    mag = np.abs(force)
    soft = lin + span * np.tanh((mag - lin) / span)
    return np.where(mag <= lin, force, np.sign(force) * soft)


class NumpyPlant:
    """The isolated plant as numpy arrays: ``ẋ = A x + B_u u + B_r r``, its 24 sensors, the
    pelvis acceleration and the strokes; and the road heights sampled at ``t_k = k dt``."""

    def __init__(self, params, road, speed, duration, dt):
        import jax.numpy as jnp

        from ambujax import model as M
        from ambujax import sensors
        from ambujax.road import wheel_inputs

        model = M.build_model(params, "isolated")
        ss = M.state_space(model)
        self.a, self.b_u, self.b_r = (np.asarray(m) for m in (ss.a, ss.b_u, ss.b_r))
        s = sensors.sensor_output(model)
        self.s_c, self.s_du, self.s_dr = (np.asarray(m) for m in (s.c, s.d_u, s.d_r))
        pel = M.acceleration_output(model, model.patient_rows[:1])
        self.pelvis = tuple(np.asarray(m) for m in (pel.c, pel.d_u, pel.d_r))
        self.n = int(round(duration / dt))
        self.dt = dt
        self.t = np.arange(self.n + 1) * dt
        self.r = np.asarray(wheel_inputs(road, speed, params.geometry.wheelbase,
                                         jnp.asarray(self.t)))

    def pelvis_acc(self, xs, u, r):
        c, du, dr = self.pelvis
        return (xs @ c.T + u @ du.T + r @ dr.T)[:, 0]


class NumpyMRAC:
    """The MRAC's sampled law in numpy (what a user would write next to solve_ivp).

    Constants from scipy: the reference model discretized by `scipy.linalg.expm` (zero-order
    hold), P from `scipy.linalg.solve_continuous_lyapunov`; the initial (ideal) gains, the
    projection bounds and the geometry are read from the ambujax controller's fields.
    """

    def __init__(self, ctl, dt):
        from scipy.linalg import expm, solve_continuous_lyapunov

        a_r, e, b_m = (np.asarray(m) for m in ctl.reference_matrices())
        b_in = np.concatenate([e, b_m], axis=1)
        n, m = b_in.shape
        big = np.zeros((n + m, n + m))
        big[:n, :n], big[:n, n:] = a_r, b_in
        ex = expm(big * dt)
        self.phi_r, self.g_in = ex[:n, :n], ex[:n, n:]
        self.p = solve_continuous_lyapunov(a_r.T, -np.diag(np.asarray(ctl.q)))
        kx0, kr0, th0 = (np.asarray(g) for g in ctl.ideal_gains(ctl.design))
        self.kx0, self.kr0, self.th0 = kx0, kr0, th0
        d = ctl.design
        self.s_pinv = np.asarray(d.s_pinv)
        self.alloc = np.asarray(d.alloc)
        self.peak = float(d.peak_force)
        self.n_r = ctl.n_r
        self.gx = np.broadcast_to(np.asarray(ctl.gamma_x, float), (6,))[:, None]
        self.gr = np.broadcast_to(np.asarray(ctl.gamma_r, float), (self.n_r,))[:, None]
        self.gth = float(ctl.gamma_theta)
        self.bx, self.br = np.asarray(ctl.bound_x), np.asarray(ctl.bound_r)
        self.bth = np.asarray(ctl.bound_theta)
        self.sigma, self.dead = float(ctl.sigma), float(ctl.dead_zone)
        self.n_preview = ctl.n_preview
        self.dt = dt
        k = ctl.n_preview
        if k:
            a = float(ctl.preview_pole)
            chain = a * (np.eye(k, k=-1) - np.eye(k))
            b_chain = a * np.eye(k, 1)
            al, bl = np.kron(np.eye(2), chain), np.kron(np.eye(2), b_chain)
            big = np.zeros((2 * k + 2, 2 * k + 2))
            big[:2 * k, :2 * k], big[:2 * k, 2 * k:] = al, bl
            ex = expm(big * dt)
            self.phi_l, self.g_l = ex[:2 * k, :2 * k], ex[:2 * k, 2 * k:]
        self.reset()

    def reset(self):
        self.x_ref = np.zeros(6)
        self.k_x, self.k_r, self.theta = self.kx0.copy(), self.kr0.copy(), self.th0.copy()
        self.lag = np.zeros(2 * self.n_preview)

    def step(self, y):
        """Commanded motor forces (4,) from the 24 sensor readings `y` (`ambujax.sensors`)."""
        sp = self.s_pinv
        stroke, comp_v, body_v, body_a = y[0:4], y[8:12], y[12:16], y[20:24]
        x = np.concatenate([sp @ stroke, sp @ comp_v])
        v_b, a_b = sp @ body_v, sp @ body_a
        r = np.concatenate([v_b, a_b, self.lag])
        err = x - self.x_ref
        tau = self.k_x.T @ x + self.k_r.T @ r - self.theta[0]
        u = self.alloc @ tau
        s = np.clip((np.abs(u) / self.peak - 0.85) / 0.15, 0.0, 1.0)
        freeze = float(np.prod(1.0 - s * s * (3.0 - 2.0 * s)))
        pe = self.p @ err
        epb = pe[3:]
        if self.dead > 0:
            dz = self.dead ** 2
            zone = min(max((float(err @ pe) - dz) / dz, 0.0), 1.0)
        else:
            zone = 1.0
        rate = self.dt * freeze * zone
        leak = self.sigma * math.sqrt(float(epb @ epb))
        k_x = self.k_x - rate * self.gx * (np.outer(x, epb) + leak * (self.k_x - self.kx0))
        k_r = self.k_r - rate * self.gr * (np.outer(r, epb) + leak * (self.k_r - self.kr0))
        theta = self.theta + rate * self.gth * (epb[None, :] - leak * (self.theta - self.th0))
        self.k_x = np.clip(k_x, self.kx0 - self.bx, self.kx0 + self.bx)
        self.k_r = np.clip(k_r, self.kr0 - self.br, self.kr0 + self.br)
        self.theta = np.clip(theta, self.th0 - self.bth, self.th0 + self.bth)
        self.x_ref = self.phi_r @ self.x_ref + self.g_in @ np.concatenate([v_b, r])
        if self.n_preview:
            front = np.array([0.5 * (body_v[0] + body_v[1]), 0.5 * (body_v[0] - body_v[1])])
            self.lag = self.phi_l @ self.lag + self.g_l @ front
        return u


def scipy_mrac_loop(plant: NumpyPlant, mrac: NumpyMRAC, rtol=1e-6, saturation=True):
    """The sampled-data MRAC loop: solve_ivp (RK45) over every sample interval, force held.

    Returns ``(xs, u_cmd, u)``: plant states at the samples and the commanded / applied forces."""
    from scipy.integrate import solve_ivp

    a, b_u, b_r = plant.a, plant.b_u, plant.b_r
    n, dt, r = plant.n, plant.dt, plant.r
    mrac.reset()
    x = np.zeros(a.shape[0])
    u = np.zeros(4)
    xs, ucs, us = np.empty((n, x.size)), np.empty((n, 4)), np.empty((n, 4))

    def rhs(t, xx, const, slope, t0):
        return a @ xx + const + (t - t0) * slope

    for k in range(n):
        y = plant.s_c @ x + plant.s_du @ u + plant.s_dr @ r[k]
        u_cmd = mrac.step(y)
        u = saturate_np(u_cmd, mrac.peak) if saturation else u_cmd
        xs[k], ucs[k], us[k] = x, u_cmd, u
        t0 = plant.t[k]
        const = b_u @ u + b_r @ r[k]
        slope = b_r @ (r[k + 1] - r[k]) / dt
        sol = solve_ivp(rhs, (t0, t0 + dt), x, method="RK45", rtol=rtol,
                        args=(const, slope, t0))
        x = sol.y[:, -1]
    return xs, ucs, us


def scipy_passive(plant: NumpyPlant, rtol=1e-6):
    """One solve_ivp (RK45) over the whole ride on the passive plant; states at the samples."""
    from scipy.integrate import solve_ivp

    a, b_r, r, dt, n = plant.a, plant.b_r, plant.r, plant.dt, plant.n

    def rhs(tt, x):
        k = min(int(tt / dt), n - 1)
        frac = tt / dt - k
        return a @ x + b_r @ ((1 - frac) * r[k] + frac * r[k + 1])

    sol = solve_ivp(rhs, (0.0, plant.t[n - 1]), np.zeros(a.shape[0]), method="RK45", rtol=rtol,
                    t_eval=plant.t[:n])
    return sol.y.T


def control_passive(plant: NumpyPlant):
    """python-control `forced_response` of the passive plant, output the pelvis acceleration."""
    import control

    c, _, dr = plant.pelvis
    sys_ = control.ss(plant.a, plant.b_r, c, dr)
    resp = control.forced_response(sys_, plant.t[:plant.n], plant.r[:plant.n].T)
    return np.asarray(resp.outputs).reshape(-1)


def numpy_recurrence(plant: NumpyPlant):
    """ambujax's exact passive recurrence (plant states only) stepped in a numpy loop."""
    from ambujax._lti import c2d

    phi, _, g_0, g_1 = (np.asarray(m) for m in c2d(plant.a, plant.b_u, plant.b_r, plant.dt))
    r, n = plant.r, plant.n

    def loop():
        x = np.zeros(phi.shape[0])
        xs = np.empty((n, x.size))
        for k in range(n):
            xs[k] = x
            x = phi @ x + g_0 @ r[k] + g_1 @ r[k + 1]
        return xs

    return loop


def compare_forward(duration=10.0, dt=1e-3, repeats=5, controllers=("passive", "skyhook", "mrac"),
                    baselines=("scipy", "control", "numpy"), baseline_repeats=1,
                    baseline_duration=None):
    """One closed-loop simulation: ambujax (`ambujax.bench.forward`) against its baselines.

    `baseline_duration` (default: `duration`) shortens the scipy MRAC loop, whose time is then
    scaled by ``duration / baseline_duration`` (it is linear in the number of samples) and its
    agreement checked over the shorter ride against an ambujax run of that length."""
    out, trajs = B.forward(duration, dt, repeats, controllers)
    params = P.Params()
    plant = NumpyPlant(params, B._bench_road(duration), 20 * B.KMH, duration, dt)
    scipy_ok = control_ok = True
    if "scipy" in baselines or "control" in baselines:
        try:
            import scipy  # noqa: F401
        except ImportError as e:
            _missing("scipy", e)
            scipy_ok = False
    if "control" in baselines:
        try:
            import control  # noqa: F401
        except ImportError as e:
            _missing("python-control", e)
            control_ok = False

    if "passive" in trajs:
        ref = np.asarray(trajs["passive"].pelvis_acc)
        zero_u = np.zeros((plant.n, 4))
        p_s = out["ambujax_passive_run_s"]
        if "numpy" in baselines:
            loop = numpy_recurrence(plant)
            out["numpy_loop_passive_run_s"] = B._best(loop, baseline_repeats)
            out["numpy_loop_passive_max_rel_diff_pelvis_acc"] = _rel_diff(
                plant.pelvis_acc(loop(), zero_u, plant.r[:plant.n]), ref)
            out["ratio_numpy_loop_over_ambujax_passive"] = out["numpy_loop_passive_run_s"] / p_s
        if "scipy" in baselines and scipy_ok:
            xs = []
            out["scipy_rk45_passive_run_s"] = B._best(lambda: xs.append(scipy_passive(plant)),
                                                    baseline_repeats)
            out["scipy_rk45_passive_max_rel_diff_pelvis_acc"] = _rel_diff(
                plant.pelvis_acc(xs[-1], zero_u, plant.r[:plant.n]), ref)
            out["ratio_scipy_rk45_over_ambujax_passive"] = out["scipy_rk45_passive_run_s"] / p_s
        if "control" in baselines and scipy_ok and control_ok:
            ys = []
            out["control_forced_response_passive_run_s"] = B._best(
                lambda: ys.append(control_passive(plant)), max(baseline_repeats, 3))
            out["control_forced_response_passive_max_rel_diff_pelvis_acc"] = _rel_diff(ys[-1], ref)
            out["ratio_control_over_ambujax_passive"] = (
                out["control_forced_response_passive_run_s"] / p_s)

    if "mrac" in trajs and "scipy" in baselines and scipy_ok:
        bd = duration if baseline_duration is None else min(float(baseline_duration), duration)
        traj, bplant = trajs["mrac"], plant
        if bd < duration:
            # The first `bd` s of the same road (ambujax run over them too, for the check).
            bplant = NumpyPlant(params, B._bench_road(duration), 20 * B.KMH, bd, dt)
            traj = _forward_on(params, duration, bd, dt)
        mrac = NumpyMRAC(B.mrac_controller(params), dt)
        res = []
        t = B._best(lambda: res.append(scipy_mrac_loop(bplant, mrac)), baseline_repeats)
        xs, ucs, us = res[-1]
        out["scipy_rk45_mrac_ride_s"] = bd
        out["scipy_rk45_mrac_run_s"] = t * duration / bd
        out["scipy_rk45_mrac_max_rel_diff_pelvis_acc"] = _rel_diff(
            bplant.pelvis_acc(xs, us, bplant.r[:bplant.n]), traj.pelvis_acc)
        out["scipy_rk45_mrac_max_rel_diff_force"] = _rel_diff(us, traj.force)
        out["ratio_scipy_rk45_over_ambujax_mrac"] = (out["scipy_rk45_mrac_run_s"]
                                                     / out["ambujax_mrac_run_s"])
    return out


def _forward_on(params, duration, bd, dt):
    """ambujax MRAC trajectory over the first `bd` s of the `duration`-long benchmark road."""
    import jax
    import jax.numpy as jnp

    run = B._sim_program(float(bd), float(dt), "float64")
    return jax.block_until_ready(run(params, B._bench_road(duration), B.mrac_controller(params),
                                     jnp.asarray(20 * B.KMH)))


