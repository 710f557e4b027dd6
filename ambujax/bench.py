"""Benchmarks of ambujax itself (``ambujax bench``).

Every figure is measured **in one process, side by side** with its reference where it has one,
and reported as a ratio: the machines these run on are shared and noisy, so absolute times vary
between runs. Timings are the best of a few repeats *after* compilation; compile time is
reported separately.

Measurements (each a function returning a dict of plain numbers, reused by the scripts in
``benchmarks/``):

* `forward` — one closed-loop simulation of the isolated model at 1 kHz (Watt hump, 20 km/h) for
  the passive, skyhook and MRAC loops: compile time, run time, traces. The same loops written in
  numpy and scipy, and python-control's LTI response, are *not* part of the package: they are
  ``benchmarks/baselines.py``, whose `compare_forward` times them beside `forward` (``python
  benchmarks/bench_simulate.py``; ``python benchmarks/bench_quick.py`` for this module's table
  with those ratios filled in).
* `gradient` — the full design objective (`ambujax.design.make_problem`): one forward
  evaluation, its reverse-mode gradient w.r.t. every design scalar, and a *measured* central
  finite-difference gradient (2n forward evaluations; k of the n pairs timed and scaled by n/k
  when ``fd_pairs < n``), with the FD/AD agreement; peak memory of a 20 s gradient with and
  without `remat` (XLA's compiled memory analysis).
* `batch` — simulations per second for many designs with distinct physical parameters (air-spring
  volume and damping, compartment mass; the MRAC designed on each design's parameters), float64
  and float32, and the achieved GFLOP/s (XLA's cost analysis of the compiled program) against
  the machine's dgemm/sgemm GFLOP/s (`gemm`), the roofline fraction.
* `optimization` — wall time of `optimize(make_problem(), max_iter=N)`, s/iteration, compile
  time, and the number of simulator traces during the iterations (must be 0).

`quick` runs a short version of all of them (its `tiny` smoke run: the rides and the batch) (shorter rides, fewer repeats, batches up to 1024
designs, a few optimizer iterations) and `table` prints one table: quantity, ambujax, baseline,
ratio, target, met. Compiled programs are cached per process, so a second run in one process
reports near-zero compile times.
"""

from __future__ import annotations

import datetime
import functools
import json
import math
import platform
import sys
import time

import numpy as np

from . import _xla

KMH = 1.0 / 3.6

TARGETS = {
    "forward_speedup_vs_scipy_rk45": 250.0,
    "static_ride_over_floor": 1.5,
    "gradient_over_forward": 3.0,
    "batch_1024_f64_sims_per_s": 2000.0,
    "compile_s": 5.0,
    "gradient_memory_20s_MB": 100.0,
    "optimization_150_s": 120.0,
}
"""The performance targets: ≥ 250× scipy RK45 for one MRAC simulation; a passive or
static-feedback ride (its metrics alone) within 1.5× the loop's floor (`floor`); gradient ≤ 3× one
forward, ≥ 2000 simulations/s at 1024 designs (float64, 10 s rides), compile ≤ 5 s, 20 s
gradient memory ≤ 100 MB, default optimization (150 iterations) ≤ 2 min."""


def _best(fn, repeats):
    """Best wall time of `repeats` calls of `fn` (its result blocked on)."""
    import jax

    best = math.inf
    for _ in range(max(1, int(repeats))):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - t0)
    return best


def _rel_diff(a, b):
    """max |a − b| / max |b| (b the reference)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = float(np.max(np.abs(b)))
    return float(np.max(np.abs(a - b)) / scale) if scale > 0 else float(np.max(np.abs(a - b)))


def machine() -> str:
    """The machine, Python, JAX and its platform, and whether loops run as single kernels
    (`ambujax.loop_kernels`: every timing depends on it)."""
    import jax

    return (f"{platform.machine()}, {platform.processor() or 'cpu'}, python "
            f"{platform.python_version()}, jax {jax.__version__} ({jax.devices()[0].platform}), "
            f"loop kernels {_xla.loop_kernels()['state']}")


def versions() -> dict:
    """Name and version of ambujax, jax and each baseline package (None when missing)."""
    import jax

    import ambujax

    out = {"ambujax": ambujax.__version__, "jax": jax.__version__, "numpy": np.__version__}
    for mod in ("scipy", "control"):
        try:
            out[mod] = __import__(mod).__version__
        except ImportError:
            out[mod] = None
    return out


# ----------------------------------------------------------------------------------------------
# Shared compiled programs (cached per process)


def _controller(kind, params=None):
    """The registered controller `kind` with its declared defaults (the MRAC: the paper's
    design), designed on `params` (default: the paper's)."""
    from . import controllers
    from . import params as P

    return controllers.get(kind).make(P.Params() if params is None else params)


def mrac_controller(params=None):
    """The benchmark's MRAC: the paper's design (the registry's defaults)."""
    return _controller("mrac", params)


@functools.lru_cache(maxsize=None)
def _sim_program(duration, dt, dtype_name):
    """A jitted ``(params, road, controller, speed) -> Trajectory`` (one per settings)."""
    import equinox as eqx
    import jax.numpy as jnp

    from . import simulation as S

    dtype = jnp.dtype(dtype_name)

    @_xla.jit
    def run(params, road, controller, speed):
        return S.simulate(params, road, controller, speed=speed, duration=duration, dt=dt,
                          dtype=dtype)

    return run


def _bench_road(duration):
    from .road import WattHump

    # The hump early enough that a shortened (quick) ride still crosses it at 20 km/h.
    return WattHump(start=min(1.0, 0.2 * duration))


def ambujax_forward(kind, duration=10.0, dt=1e-3, repeats=5, dtype="float64"):
    """Compile time, steady run time and traces of one ambujax simulation; and the trajectory."""
    import jax
    import jax.numpy as jnp

    from . import params as P
    from . import simulation as S

    params = P.Params()
    road = _bench_road(duration)
    ctl = _controller(kind, params)
    speed = jnp.asarray(20 * KMH)
    run = _sim_program(float(duration), float(dt), dtype)
    before = S.traces()
    t0 = time.perf_counter()
    traj = jax.block_until_ready(run(params, road, ctl, speed))
    compile_s = time.perf_counter() - t0
    run_s = _best(lambda: run(params, road, ctl, speed), repeats)
    return {"compile_s": compile_s, "run_s": run_s, "traces": S.traces() - before}, traj


def forward(duration=10.0, dt=1e-3, repeats=5, controllers=("passive", "skyhook", "mrac"),
            log=None):
    """One closed-loop simulation of each of `controllers`: compile time, steady run time and
    traces (``ambujax_<kind>_<figure>``). The same loops in numpy, scipy and python-control, and
    the ratios against them, are in ``benchmarks/baselines.py`` (`compare_forward`). `log`, if
    given, is called with a line of text before each controller's ride.

    **Returns:** ``(figures, trajectories)``: a flat dict of numbers, and each controller's
    `Trajectory` (for the baselines' agreement check)."""
    out = {"duration_s": duration, "dt_s": dt, "samples": int(round(duration / dt))}
    trajs = {}
    for kind in controllers:
        if log is not None:
            log(f"  {kind}: compiling and timing one {duration:g} s ride")
        res, trajs[kind] = ambujax_forward(kind, duration, dt, repeats)
        for k, v in res.items():
            out[f"ambujax_{kind}_{k}"] = v
    return out, trajs


def save_choices(duration=10.0, dt=1e-3, repeats=5, controllers=("passive", "sof", "mrac")):
    """A ride's metrics the two ways a caller gets them from `simulate`, timed alternated
    (`_time_alternated`): the trajectory, then `ride_metrics` of it (two calls, the metrics
    evaluated eagerly, ``<kind>_trajectory_then_metrics_s``), and ``save="metrics"`` (one
    program of the metrics alone, ``<kind>_save_metrics_s``); with their ratio and the largest
    relative difference of the metrics. Beside them the same program inside the caller's own
    jit (``<kind>_jitted_metrics_s``: the arguments checked once, when traced), so that
    ``<kind>_call_overhead_s`` is what a call of the public function adds: the checks of
    every argument's values and the casts."""
    import jax
    import jax.numpy as jnp

    from . import params as P
    from . import simulation as S

    params, road = P.Params(), _bench_road(duration)
    speed = jnp.asarray(20 * KMH)
    kw = dict(speed=speed, duration=float(duration), dt=float(dt))
    stages, out = {}, {}
    for kind in controllers:
        ctl = _controller(kind, params)
        both = (lambda c=ctl: S.ride_metrics(S.simulate(params, road, c, **kw)),
                lambda c=ctl: S.simulate(params, road, c, save="metrics", **kw))
        a, b = (jax.block_until_ready(f()) for f in both)  # compiled
        out[f"{kind}_save_metrics_max_rel_diff"] = max(_rel_diff(b[k], a[k]) for k in a)
        stages[f"{kind}_trajectory_then_metrics_s"], stages[f"{kind}_save_metrics_s"] = both
        jitted = _xla.jit(lambda p, c, s: S.simulate(p, road, c, speed=s, save="metrics",
                                                     duration=float(duration), dt=float(dt)))
        jax.block_until_ready(jitted(params, ctl, speed))
        stages[f"{kind}_jitted_metrics_s"] = functools.partial(jitted, params, ctl, speed)
    out.update(_time_alternated(stages, repeats))
    for kind in controllers:
        out[f"{kind}_save_metrics_speedup"] = (out[f"{kind}_trajectory_then_metrics_s"]
                                               / out[f"{kind}_save_metrics_s"])
        out[f"{kind}_call_overhead_s"] = (out[f"{kind}_save_metrics_s"]
                                          - out[f"{kind}_jitted_metrics_s"])
    return out


# ----------------------------------------------------------------------------------------------
# The loop's floor, and where a ride's time goes

FLOOR_GAIN = 1e-3
"""Gain (N per unit of reading) of the floor loop's static feedback through tanh: small, so that
the loop stays a stable plant step (the feedback's values do not change its cost)."""


@functools.lru_cache(maxsize=None)
def _floor_program(unroll, stacked=True, options=True):
    """The floor: a bare `lax.scan` of ambujax's loop shape, jitted. Per sample: the (4, ny)
    static feedback of the readings through tanh, the step on the state and the forces — one
    (nx + ny, nx + 4) product of ``[ξ; u]`` (`stacked`), or an (nx + ny, nx) product on the
    state plus an (nx + ny, 4) one on the forces — the drive added, the state and force
    recorded. `options`: compiled with ambujax's compiler options (`ambujax._xla`), or with
    XLA's defaults."""
    import jax
    import jax.numpy as jnp

    def run(f_mat, g_mat, gain, drive, xi0, y0):
        nx = f_mat.shape[1]
        fg_mat = jnp.concatenate([f_mat, g_mat], axis=1)

        def body(carry, w):
            xi, y = carry
            u = jnp.tanh(gain @ y)
            if stacked:
                z = fg_mat @ jnp.concatenate([xi, u]) + w
            else:
                z = f_mat @ xi + g_mat @ u + w
            return (z[:nx], z[nx:]), (xi, u)

        return jax.lax.scan(body, (xi0, y0), drive, unroll=unroll)[1]

    return _xla.jit(run) if options else jax.jit(run)


def _floor_plan(duration, dt, dtype, unroll=None):
    """The floor's ride: the set-up (`_plan_program`) of the benchmark's road under a controller
    that reads the sensors (a passive ride's drive has the plant state's rows alone), its front
    end not folded in, so that the step matrices and the drive have the plant's and the
    readings' rows; the unroll (the simulator's default if None) and the floor's feedback."""
    import inspect

    import jax.numpy as jnp

    from . import params as P
    from . import simulation as S

    if unroll is None:
        unroll = inspect.signature(S.simulate).parameters["unroll"].default
    dtype = jnp.dtype(dtype)
    plan = _plan_program(float(duration), float(dt), dtype.name, fold=False)(
        P.Params(), _bench_road(duration), _controller("sof"), jnp.asarray(20 * KMH, dtype))
    f_mat = plan.segments[0].f_mat
    ny = f_mat.shape[0] - f_mat.shape[1]
    return plan, int(unroll), jnp.full((4, ny), FLOOR_GAIN, dtype)


def _floor_stages(duration, dt, dtype, unroll=None):
    """The floor's four programs (`_floor_program`: one or two products, ambujax's options or
    XLA's defaults), compiled and ready to time (name -> thunk), and its shapes; `unroll`: the
    simulator's default if None."""
    import jax

    plan, unroll, gain = _floor_plan(duration, dt, dtype, unroll)
    seg = plan.segments[0]
    nx, ny = seg.f_mat.shape[1], seg.f_mat.shape[0] - seg.f_mat.shape[1]
    xi0, y0, _ = plan.carry
    args = (seg.f_mat, seg.g_mat, gain, plan.drives[0], xi0, y0)
    stages = {}
    for stacked, form in ((True, "one_product"), (False, "two_products")):
        for options, suffix in ((True, ""), (False, "_xla_defaults")):
            run = _floor_program(int(unroll), stacked, options)
            jax.block_until_ready(run(*args))
            stages[f"floor_{form}{suffix}_run_s"] = functools.partial(run, *args)
    info = {"floor_unroll": int(unroll), "floor_step_matrix": [int(nx + ny), int(nx)],
            "floor_feedback": [4, int(ny)]}
    return stages, info


BOUND_LEVELS = ("drive", "outputs", "metrics")
"""The floor's loop with, in turn, more of the work a ride's metrics need around it
(`_bound_program`)."""


@functools.lru_cache(maxsize=None)
def _bound_program(level, unroll, sizes):
    """The floor's loop (`_floor_program`) inside the least a ride with ambujax's metrics does
    around any loop of that shape, to `level` (`BOUND_LEVELS`): ``drive``, the per-step
    additive terms formed from the road (one (N, 9) x (9, nx + ny) product, as the simulator
    forms them); ``outputs``, with the outputs the metrics read (the first group of
    `ambujax.simulation._output_rows`, of block sizes `sizes`) and their peaks; ``metrics``,
    with the Wk/Wj weighting filters and the ISO 2631-1 metrics too (`ride_metrics`' a_w,
    a_w_head, VDV, MTVV). No set-up (the step matrices, road heights and weights are given),
    no controller, no outcome checks: a bound that a passive or static-feedback ride can only
    approach, not a ride."""
    import jax.numpy as jnp

    from . import comfort
    from . import simulation as S

    loop = _floor_program(unroll, True, True)

    def run(f_mat, g_mat, gain, weights, r, rows, offs, xi0, y0, dt):
        n = r.shape[0] - 1
        inputs = jnp.concatenate([r[:-1], r[1:], jnp.ones((n, 1), r.dtype)], axis=1)
        xi, u = loop(f_mat, g_mat, gain, inputs @ weights.T, xi0, y0)
        if level == "drive":
            return xi, u
        out = jnp.concatenate([xi, u, r[:-1], r[1:]], axis=1) @ rows.T + offs[None, :]
        peaks = jnp.max(jnp.abs(out[:, :sum(sizes[:-3])]), axis=0)
        if level == "outputs":
            return peaks, jnp.max(jnp.abs(out[:, sum(sizes[:-3]):]), axis=0)
        fb = sum(sizes[:-1])
        filtered = S._filter_outputs(out[:, fb:], dt)
        a_w, a_h = filtered[:, 0] + out[:, fb - 2], filtered[:, 1] + out[:, fb - 1]
        return (peaks, comfort.rms(a_w), comfort.rms(a_h), comfort.vdv(a_w, dt),
                comfort.mtvv(a_w, dt), jnp.max(jnp.abs(u)))

    return _xla.jit(run)  # dt, a Python float, is static under equinox's jit


def _bound_stages(duration, dt, dtype, unroll=None):
    """`_bound_program` at each of `BOUND_LEVELS` on the floor's plant, road and feedback,
    compiled and ready to time (``bound_<level>_s`` -> thunk)."""
    import jax

    from . import simulation as S

    plan, unroll, gain = _floor_plan(duration, dt, dtype, unroll)
    seg = plan.segments[0]
    rows, offs, sizes, _ = S._output_rows(seg)[0]
    xi0, y0, _ = plan.carry
    args = (seg.f_mat, seg.g_mat, gain, S._drive_weights(seg), plan.r, rows, offs, xi0, y0)
    stages = {}
    for level in BOUND_LEVELS:
        run = functools.partial(_bound_program(level, int(unroll), tuple(sizes)), *args,
                                dt=float(dt))
        jax.block_until_ready(run())
        stages[f"bound_{level}_s"] = run
    return stages


def _floor_figures(times, n):
    t = min(v for k, v in times.items() if k.startswith("floor_"))
    return {"floor_run_s": t, "floor_us_per_sample": t / n * 1e6}


def floor(duration=10.0, dt=1e-3, repeats=5, unroll=None, dtype="float64"):
    """The loop's floor: a bare `jax.lax.scan` of the shape of ambujax's closed loop, on its
    real passive plant (the isolated model's exact step matrices and the benchmark road's drive,
    ambujax's own set-up, computed outside the timing), with a static 4 x ny feedback of the
    readings through tanh and the state and force recorded at every sample, at the simulator's
    default unroll. Nothing else: no controller state, no saturation, no filters, no metrics.
    The step is timed written both ways (`_floor_program`: one stacked product, two products),
    each compiled with ambujax's compiler options and with XLA's defaults, and the floor is the
    fastest of the four.

    **Returns:** ``floor_run_s`` (best of `repeats`, the fastest variant), each variant's
    ``floor_{one_product,two_products}[_xla_defaults]_run_s``, ``floor_us_per_sample``, the
    shapes."""
    stages, info = _floor_stages(duration, dt, dtype, unroll)
    out = _time_alternated(stages, repeats)
    return {**_floor_figures(out, int(round(duration / dt))), **out, **info}


def _time_alternated(stages, repeats):
    """Best time of each thunk of `stages` over `repeats` rounds, the thunks alternated within
    each round, so that a slow period of the machine hits all alike. Each turn is two calls in a
    row, the better kept: a program's first call after another's runs on that one's caches."""
    out = {name: math.inf for name in stages}
    for _ in range(max(1, int(repeats))):
        for name, fn in stages.items():
            out[name] = min(out[name], _best(fn, 2))
    return out


@functools.lru_cache(maxsize=None)
def _plan_program(duration, dt, dtype_name, fold=True):
    """jit of the simulator's set-up stage (`ambujax.simulation._plan`) for one ride (`fold`:
    a controller's front end folded into the step matrices, as `simulate` does)."""
    import equinox as eqx
    import jax.numpy as jnp

    from . import simulation as S

    n = int(round(duration / dt))

    @_xla.jit
    def plan(params, road, controller, speed):
        return S._plan(params, road, controller, speed, None, None, config="isolated",
                       n_steps=n, dt=dt, dtype=jnp.dtype(dtype_name), check_dt=True,
                       fold=fold)

    return plan


def _xla_program(compiled):
    """JAX's compiled program inside an `equinox` one (`ambujax._xla.jit(...).lower(...)
    .compile()`), for its text and its analyses."""
    return getattr(compiled, "compiled", compiled)


def _loop_kernels(compiled, unroll, n_steps, operations=False):
    """Kernels (fusions, dots, custom calls) XLA launches per sample in the simulator's loop of
    a compiled program: those of the body of the while loop of ``n_steps // unroll`` trips (the
    first such), over the unroll factor — or ``1 / n_steps`` where XLA compiled that loop as one
    kernel (`ambujax._xla.LOOP_KERNEL_BYTES`: the loop's computation is called as an
    ``xla_cpu_small_call``). `operations`: count the body's fused operations per sample even
    then (the loop's structure, whichever way XLA runs it)."""
    import re

    text = _xla_program(compiled).as_text()
    body_name = None
    for m in re.finditer(r" while\([^\n]*?body=(%[\w.\-]+)[^\n]*?known_trip_count\":\{\"n\":"
                         r"\"(\d+)\"", text):
        if int(m.group(2)) == n_steps // unroll:
            body_name, at = m.group(1), m.start()
            break
    if body_name is None:
        return float("nan")
    parent = re.findall(r"\n(?:ENTRY )?(%[\w.\-]+) \(", text[:at])
    if not operations and parent and re.search(
            r"to_apply=" + re.escape(parent[-1]) + r"[,\s][^\n]*xla_cpu_small_call", text):
        return 1.0 / n_steps
    start = text.find("\n" + body_name + " ")
    body = text[start:text.find("\n}", start)]
    ops = re.findall(r"= \S+ ([a-z][a-z\-]*)\(", body)
    work = sum(op in ("fusion", "dot", "custom-call", "convolution", "sort", "reduce",
                      "dynamic-slice", "dynamic-update-slice", "scatter", "gather")
               for op in ops)
    return work / unroll


def ride_loop_kernels(kind="mrac", duration=1.0, dt=1e-3):
    """Kernels per sample (`_loop_kernels`) in the loop of one compiled ride of controller
    `kind` as `ambujax.simulate` runs it: about ``1 / n_steps`` where XLA compiles the loop as
    one kernel (`ambujax._xla.LOOP_KERNEL_BYTES`)."""
    import inspect

    import jax.numpy as jnp

    from . import params as P
    from . import simulation as S

    params = P.Params()
    args = (params, _bench_road(duration), _controller(kind, params), jnp.asarray(20 * KMH))
    unroll = inspect.signature(S.simulate).parameters["unroll"].default
    compiled = _sim_program(float(duration), float(dt), "float64").lower(*args).compile()
    return _loop_kernels(compiled, unroll, int(round(duration / dt)))


def _breakdown_stages(kind, duration=10.0, dt=1e-3, dtype="float64"):
    """The stages of one ride of controller `kind`, compiled and ready to time (name -> thunk),
    and the loop's kernels per sample. Each stage of the simulator is compiled as a program of
    its own and timed on the previous stage's outputs —

    - ``setup``: `ambujax.simulation._plan` — the exact discretizations (matrix exponentials),
      the road under the wheels, the sensor errors, the loop's per-step drive;
    - ``loop``: `ambujax.simulation._run` — the closed loop over the samples;
    - ``assemble``: `ambujax.simulation._assemble` — the outputs of the recorded states, the
      Wk/Wj weighting filters, the outcome code;
    - ``metrics``: `ambujax.simulation.ride_metrics` of the trajectory;

    and the whole ride in one program, as `simulate` runs it (``ride``: the trajectory) and as
    the design objective uses it (``ride_metrics``: the metrics alone, so XLA drops what they do
    not need). Stage times can add up to more than the whole: in one program XLA fuses across
    the stages and drops unused outputs. ``loop_kernels_per_sample``: the kernels XLA launches
    per sample in the compiled loop (`_loop_kernels`) — on a CPU each costs its own dispatch, so
    this count, not the arithmetic, sets the loop's time."""
    import inspect

    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from . import params as P
    from . import simulation as S

    unroll = inspect.signature(S.simulate).parameters["unroll"].default
    dtype = jnp.dtype(dtype)
    params = P.Params()
    road = _bench_road(duration)
    ctl = _controller(kind, params)
    speed = jnp.asarray(20 * KMH, dtype)
    plan_fn = _plan_program(float(duration), float(dt), dtype.name)
    plan = plan_fn(params, road, ctl, speed)
    static = S._loop_static(plan, ctl, dt=float(dt), dtype=dtype, saturation=True,
                            unroll=unroll, remat=False)
    peak = jnp.asarray(params.motor.peak_force, dtype)
    loop_fn = _xla.jit(lambda plan, c, pk: S._run(plan, c, pk, None, static, True))
    hists = loop_fn(plan, ctl, peak)
    asm_fn = _xla.jit(lambda plan, h: S._assemble(plan, h, dt=float(dt),
                                                 config="isolated"))
    traj = asm_fn(plan, hists)
    met_fn = _xla.jit(S.ride_metrics)
    ride_fn = _sim_program(float(duration), float(dt), dtype.name)
    whole_fn = _xla.jit(lambda p, c, s: S.ride_metrics(S.simulate(
        p, road, c, speed=s, duration=float(duration), dt=float(dt), dtype=dtype))).lower(
        params, ctl, speed).compile()
    stages = {
        "setup": lambda: plan_fn(params, road, ctl, speed),
        "loop": lambda: loop_fn(plan, ctl, peak),
        "assemble": lambda: asm_fn(plan, hists),
        "metrics": lambda: met_fn(traj),
        "ride": lambda: ride_fn(params, road, ctl, speed),
        "ride_metrics": lambda: whole_fn(params, ctl, speed),
    }
    for fn in stages.values():
        jax.block_until_ready(fn())  # compiled
    kernels = _loop_kernels(whole_fn, unroll, int(round(duration / dt)))
    return {f"{kind}_{name}_s": fn for name, fn in stages.items()}, {
        f"{kind}_loop_kernels_per_sample": kernels}


def breakdown(kind, duration=10.0, dt=1e-3, repeats=5, dtype="float64"):
    """Where one ride of controller `kind` spends its time (`_breakdown_stages`): each stage's
    best time over `repeats` rounds, the stages alternated, and the loop's kernels per
    sample."""
    stages, info = _breakdown_stages(kind, duration, dt, dtype)
    return {**_time_alternated(stages, repeats), **info}


def floor_table(duration=10.0, dt=1e-3, repeats=5, controllers=("passive", "sof", "mrac"),
                log=None):
    """The floor (`floor`), the floor with a ride's least work around it (`_bound_program`,
    ``bound_<level>_s``) and each controller's `breakdown`, in one process: every program
    compiled first, then `repeats` rounds that time each in turn (`_time_alternated`; the best
    of the rounds is kept), with every time also as a multiple of the floor (``*_over_floor``)."""
    say = log or (lambda message: None)
    say("  the floor: a bare lax.scan of the loop's shape, and with a ride's work around it")
    stages, out = _floor_stages(duration, dt, "float64")
    stages.update(_bound_stages(duration, dt, "float64"))
    for kind in controllers:
        say(f"  {kind}: each stage of one ride compiled on its own")
        more, info = _breakdown_stages(kind, duration, dt)
        stages.update(more)
        out.update(info)
    say(f"  timing them all, alternated, {max(1, int(repeats))} rounds")
    times = _time_alternated(stages, repeats)
    out.update(times)
    out.update(_floor_figures(times, int(round(duration / dt))))
    for k in [k for k in times if k.split("_")[0] in (*controllers, "bound")]:
        out[k[:-2] + "_over_floor"] = out[k] / out["floor_run_s"]
    return out


# ----------------------------------------------------------------------------------------------
# Gradient of the design objective


@functools.lru_cache(maxsize=None)
def _problem(duration, dt, scenarios, remat, controller=None):
    """The design problem over `scenarios` (cached): of the default controller, or over the
    default variables of `controller`."""
    from . import design as D

    space = None if controller is None else D.design_space(controller=controller)
    return D.make_problem(space, scenarios=scenarios, duration=duration, dt=dt, remat=remat)


def _scenarios(spec):
    from . import design as D

    if spec is None:
        return D.DEFAULT_SCENARIOS
    return tuple(spec)


_OBJECTIVE_PROGRAMS = {}


def _objective_programs(problem):
    """Jitted forward and gradient of the objective on the flat design vector (cached)."""
    import jax
    from jax.flatten_util import ravel_pytree

    hit = _OBJECTIVE_PROGRAMS.get(id(problem))
    if hit is not None and hit[0] is problem:
        return hit[1]

    _, unravel = ravel_pytree(problem.space.initial())
    fwd = _xla.jit(lambda v: problem.evaluate(unravel(v))[0])
    grad = _xla.jit(jax.grad(lambda v: problem.evaluate(unravel(v))[0]))
    _OBJECTIVE_PROGRAMS[id(problem)] = (problem, (fwd, grad))
    return fwd, grad


_COMPILED = {}
"""Ahead-of-time compiled programs (``jit(...).lower(...).compile()`` is not cached by JAX)."""


def gradient_memory_mb(duration=20.0, dt=1e-3, remat=True):
    """Memory (MB: temporaries + arguments + outputs) of the compiled gradient of a one-scenario
    objective (Watt hump, 20 km/h) over `duration` s, from XLA's memory analysis (compiled, not
    run). The normalizing reference metrics are set to 1 instead of simulated: they do not change
    the program."""
    import jax
    import jax.numpy as jnp

    from . import design as D

    key = ("gradient_memory", float(duration), float(dt), bool(remat))
    if key not in _COMPILED:
        space = D.design_space()
        sc = D.scenario_batch((D.Scenario("watt", 20.0),), space.base)
        one = D.Problem(space=space, batch=sc, reference={k: jnp.ones(1) for k in D.COMFORT},
                        duration=float(duration), dt=float(dt), remat=bool(remat))
        zz = one.space.initial()
        _COMPILED[key] = _xla.jit(jax.grad(lambda q: one.evaluate(q)[0])).lower(zz).compile()
    mem = _xla_program(_COMPILED[key]).memory_analysis()
    if mem is None:
        return float("nan")
    total = mem.temp_size_in_bytes + mem.argument_size_in_bytes + mem.output_size_in_bytes
    return total / 2 ** 20


def gradient(duration=8.0, dt=1e-3, repeats=3, fd_pairs=None, fd_step=1e-5, scenarios=None,
             memory_duration=20.0, memory_remat=(False, True), controller=None, log=None):
    """The design objective: forward, reverse-mode gradient and a measured central-FD gradient.

    `fd_pairs`: how many of the n central-difference pairs to time (all by default); the FD time
    is scaled by n/k. `memory_remat`: the `remat` settings whose 20 s gradient memory is
    measured (empty: none). `controller`: the design problem's (None: the default). `log`, if
    given, is called with a line of text before each step that compiles."""
    import jax
    from jax.flatten_util import ravel_pytree

    say = log or (lambda message: None)
    out = {}
    t0 = time.perf_counter()
    say("  building the problem (its reference rides)")
    prob = _problem(float(duration), float(dt), _scenarios(scenarios), False, controller)
    out["problem_setup_s"] = time.perf_counter() - t0
    out["scenarios"] = int(prob.batch.speed.shape[0])
    out["duration_s"] = duration
    v, _ = ravel_pytree(prob.space.initial())
    n = int(v.size)
    out["n_design_scalars"] = n
    fwd, grad = _objective_programs(prob)
    say("  compiling the objective")
    t0 = time.perf_counter()
    jax.block_until_ready(fwd(v))
    out["forward_compile_s"] = time.perf_counter() - t0
    say("  compiling its gradient")
    t0 = time.perf_counter()
    g_ad = np.asarray(jax.block_until_ready(grad(v)))
    out["gradient_compile_s"] = time.perf_counter() - t0
    out["forward_s"] = _best(lambda: fwd(v), repeats)
    out["gradient_s"] = _best(lambda: grad(v), repeats)
    out["ratio_gradient_over_forward"] = out["gradient_s"] / out["forward_s"]
    out["finite_difference_gradient_s_estimate"] = 2 * n * out["forward_s"]

    k = n if fd_pairs is None else max(1, min(int(fd_pairs), n))
    say(f"  timing the objective, the gradient and {k} central-difference pair(s)")
    idx = np.unique(np.linspace(0, n - 1, k).round().astype(int))
    k = int(idx.size)
    vn = np.asarray(v)
    g_fd = np.empty(k)
    t0 = time.perf_counter()
    for j, i in enumerate(idx):
        e = np.zeros(n)
        e[i] = fd_step
        g_fd[j] = (float(fwd(vn + e)) - float(fwd(vn - e))) / (2 * fd_step)
    t_k = time.perf_counter() - t0
    out["fd_pairs_timed"] = k
    out["finite_difference_gradient_s"] = t_k * n / k
    out["fd_step"] = fd_step
    out["fd_vs_ad_max_rel_diff"] = _rel_diff(g_fd, g_ad[idx])
    out["ratio_fd_over_ad_gradient"] = out["finite_difference_gradient_s"] / out["gradient_s"]
    for remat in memory_remat:
        say(f"  compiling a {memory_duration:g} s gradient (remat {remat}) for its memory")
        out[f"gradient_memory_{memory_duration:g}s_remat_{remat}_MB"] = gradient_memory_mb(
            memory_duration, dt, remat)
    return out


# ----------------------------------------------------------------------------------------------
# Batched throughput and the roofline


def gemm(n=2048, repeats=5):
    """Measured dgemm and sgemm GFLOP/s: a jitted ``jnp.dot`` of two n x n matrices."""
    import jax
    import jax.numpy as jnp

    out = {}
    rng = np.random.default_rng(0)
    for name, dt in (("dgemm", jnp.float64), ("sgemm", jnp.float32)):
        a = jnp.asarray(rng.standard_normal((n, n)), dt)
        b = jnp.asarray(rng.standard_normal((n, n)), dt)
        f = _xla.jit(jnp.dot)
        jax.block_until_ready(f(a, b))
        t = _best(lambda: f(a, b), repeats)
        out[f"{name}_{n}_GFLOPs"] = 2.0 * n ** 3 / t / 1e9
    return out


def _designs(size, seed=0):
    """`size` distinct designs: air-spring volume (m³), damping (N s/m), compartment mass (kg)."""
    rng = np.random.default_rng(seed)
    vol = 0.00724994 * rng.uniform(0.6, 1.6, size)
    damp = np.exp(rng.uniform(np.log(5.0), np.log(2000.0), size))
    mass = 1105.0 * rng.uniform(0.9, 1.2, size)
    return vol, damp, mass


@functools.lru_cache(maxsize=None)
def _batch_program(kind, duration, dt, dtype_name, n_devices=1, layout="vmap"):
    """jit of a batch of designs' rides -> (a_w, max stroke, status) per design: ``layout``
    ``"vmap"`` (one vectorized program over the designs) or ``"map"`` (`jax.lax.map`: the
    designs one after another, each as a single ride's program); with `n_devices` > 1, the
    designs sharded over the first `n_devices` devices (`jax.shard_map`, each device running
    its own share so, no communication)."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from . import params as P
    from .simulation import ride_metrics, simulate

    dtype = jnp.dtype(dtype_name)
    base = P.Params()
    road = _bench_road(duration)

    def one(vol, damp, mass):
        p = eqx.tree_at(lambda q: (q.air_spring.volume, q.air_spring.damping, q.compartment.mass),
                        base, (vol, damp, mass))
        ctl = _controller(kind, p)
        traj = simulate(p, road, ctl, speed=20 * KMH, duration=duration, dt=dt, dtype=dtype)
        m = ride_metrics(traj)
        return m["a_w"], m["max_stroke"], traj.status

    if layout == "vmap":
        many = jax.vmap(one)
    elif layout == "map":
        def many(vol, damp, mass):
            return jax.lax.map(lambda d: one(*d), (vol, damp, mass))
    else:
        raise ValueError(f"layout = {layout!r} must be 'vmap' or 'map'.")
    if n_devices == 1:
        return _xla.jit(many), dtype
    mesh = jax.sharding.Mesh(np.asarray(jax.devices()[:n_devices]), ("designs",))
    spec = jax.sharding.PartitionSpec("designs")
    return _xla.jit(jax.shard_map(many, mesh=mesh, in_specs=spec, out_specs=spec,
                                 check_vma=False)), dtype


def _cost_flops(compiled):
    ca = _xla_program(compiled).cost_analysis()
    if isinstance(ca, (list, tuple)):
        ca = ca[0] if ca else {}
    return float(ca.get("flops", float("nan"))) if ca else float("nan")


def batch(sizes=(1, 64, 1024, 8192), dtypes=("float64", "float32"),
          controllers=("passive", "mrac"), duration=10.0, dt=1e-3, chunk=64, repeats=3,
          gemm_n=2048, flop_check=True, log=None, devices=1, layout="vmap"):
    """Simulations per second for `sizes` distinct designs, and the roofline fraction.

    Batches up to `chunk` designs run as one vmapped call; larger ones as ``size / chunk`` calls
    of the one compiled `chunk`-design program (a host loop with asynchronous dispatch), which
    bounds the memory of the stored trajectories (each chunk is waited for before the next is
    started). Sizes of at least 1024 are timed once, smaller ones best of `repeats`. FLOPs per
    call from XLA's cost analysis of the compiled program (``flop_check``: also compare the cost
    of a ride of half the length, which must be about half, to confirm the loop's trip count is
    included). `log`, if given, is called with a line of text before each case. `devices`: the
    number of devices each chunk is sharded over (`_batch_program`; on a CPU, virtual devices:
    ``XLA_FLAGS=--xla_force_host_platform_device_count=N`` before JAX is imported), each
    device one thread. `layout`: how each device runs its designs (`_batch_program`: ``"vmap"``
    or ``"map"``).
    """
    import jax

    if devices > jax.device_count():
        raise ValueError(f"devices = {devices}, but JAX sees {jax.device_count()} device(s); on a "
                         "CPU set XLA_FLAGS=--xla_force_host_platform_device_count="
                         f"{devices} before JAX is imported.")
    out = {"duration_s": duration, "dt_s": dt, "chunk": chunk, "devices": int(devices),
           "layout": layout}
    if log is not None:
        log(f"  dgemm and sgemm of {gemm_n} x {gemm_n} (the roofline's peak)")
    out.update(gemm(gemm_n))
    a_w = {}
    for kind in controllers:
        for dname in dtypes:
            if log is not None:
                log(f"  {kind}, {dname}: compiling the {min(min(sizes), chunk)}-design program, "
                    f"timing {', '.join(str(n) for n in sizes)} designs")
            try:
                a_w.update(_batch_case(out, kind, dname, sizes, duration, dt, chunk, repeats,
                                       gemm_n, flop_check, devices, layout))
            except Exception as e:  # e.g. a controller that does not run in float32
                msg = f"{type(e).__name__}: {str(e).splitlines()[0]}"
                print(f"ambujax bench: batch {kind} {dname} failed: {msg}", file=sys.stderr)
                out[f"error_{kind}_{dname}"] = msg
        for size in sizes:  # float32's accuracy: the same designs' a_w against float64's
            pair = a_w.get((kind, "float32", size)), a_w.get((kind, "float64", size))
            if pair[0] is not None and pair[1] is not None:
                out[f"float32_vs_float64_max_rel_diff_a_w_{kind}_{size}"] = float(
                    np.max(np.abs(pair[0] - pair[1]) / np.abs(pair[1])))
    return out


def _batch_case(out, kind, dname, sizes, duration, dt, chunk, repeats, gemm_n, flop_check,
                devices=1, layout="vmap"):
    """One controller and dtype of `batch` (results into `out`); returns each size's a_w
    ({(kind, dtype, size): array})."""
    import jax
    import jax.numpy as jnp

    fn, dtype = _batch_program(kind, float(duration), float(dt), dname, int(devices), layout)
    a_ws = {}
    compiled = {}
    flops = {}
    for size in sorted(sizes):
        c = min(size, chunk)
        if c % devices:  # (a single design on two devices, say)
            out[f"skipped_{kind}_{dname}_{size}"] = f"not a multiple of {devices} devices"
            continue
        if size % c:
            raise ValueError(f"batch size {size} must be a multiple of chunk {chunk}.")
        vol, damp, mass = (jnp.asarray(a, dtype) for a in _designs(size))
        key = f"{kind}_{dname}_{size}"
        if c not in compiled:
            args = (vol[:c], damp[:c], mass[:c])
            t0 = time.perf_counter()
            ckey = ("batch", kind, float(duration), float(dt), dname, c, int(devices), layout)
            if ckey not in _COMPILED:
                _COMPILED[ckey] = fn.lower(*args).compile()
            compiled[c] = _COMPILED[ckey]
            jax.block_until_ready(compiled[c](*args))
            out[f"compile_{kind}_{dname}_batch{c}_s"] = time.perf_counter() - t0
            flops[c] = _cost_flops(compiled[c])
        prog = compiled[c]
        calls = [(vol[i:i + c], damp[i:i + c], mass[i:i + c]) for i in range(0, size, c)]

        def run_all():
            # One chunk at a time: concurrent executions would oversubscribe the cores.
            return [jax.block_until_ready(prog(*a)) for a in calls]

        t = _best(run_all, 1 if size >= 1024 else repeats)
        res = run_all()
        a_w = np.concatenate([np.asarray(r[0]) for r in res])
        a_ws[(kind, dname, size)] = a_w.astype(float)
        status = np.concatenate([np.asarray(r[2]) for r in res])
        out[f"sims_per_s_{key}"] = size / t
        out[f"time_s_{key}"] = t
        out[f"all_finite_{key}"] = bool(np.all(np.isfinite(a_w)) and np.all(status == 0))
        out[f"distinct_results_{key}"] = int(np.unique(a_w).size)
        f_call = flops[c] * len(calls)
        out[f"flops_per_sim_{key}"] = flops[c] / c
        gf = f_call / t / 1e9
        out[f"GFLOPs_{key}"] = gf
        peak = out[f"{'dgemm' if dname == 'float64' else 'sgemm'}_{gemm_n}_GFLOPs"]
        out[f"roofline_fraction_{key}"] = gf / peak
    if flop_check and 1 in compiled and devices == 1 and layout == "vmap":
        # Per call: the cost of a ride half as long must be about half.
        fn2, _ = _batch_program(kind, float(duration) / 2, float(dt), dname)
        vol, damp, mass = (jnp.asarray(a, dtype) for a in _designs(1))
        half = _cost_flops(fn2.lower(vol, damp, mass).compile())
        out[f"flops_half_ride_over_full_{kind}_{dname}"] = half / flops[1]
    if chunk in flops and 1 in flops:
        out[f"flops_chunk_over_{chunk}x_single_{kind}_{dname}"] = (
            flops[chunk] / (chunk * flops[1]))
    return a_ws


# ----------------------------------------------------------------------------------------------
# End to end: the optimizer


def optimization(max_iter=150, duration=8.0, dt=1e-3, scenarios=None, remat=False, method=None,
                 controller=None, log=None):
    """Wall time of `optimize(make_problem(...), max_iter)`; s/iteration; simulator traces.

    `method`: the inner minimizer (`ALSettings.method`; None: the default); `controller`: the
    design problem's (None: the default); `log`: called with a line of text before each phase
    (the problem's reference rides, the gradient's compilation, each iteration, the final
    check)."""
    say = log or (lambda message: None)
    import dataclasses

    from .analysis import optimize as O
    from . import simulation as S

    settings = O.ALSettings() if method is None else dataclasses.replace(O.ALSettings(),
                                                                         method=method)
    out = {"max_iter": max_iter, "method": settings.method}
    before = S.traces()
    t0 = time.perf_counter()
    say("  building the problem (its reference rides)")
    prob = _problem(float(duration), float(dt), _scenarios(scenarios), bool(remat), controller)
    out["make_problem_s"] = time.perf_counter() - t0
    out["traces_make_problem"] = S.traces() - before
    marks = []

    def progress(rec):
        marks.append((time.perf_counter(), S.traces()))
        say(f"  iteration {rec['iteration'] + 1}/{max_iter} done")

    before = S.traces()
    t_call = time.perf_counter()
    res = O.optimize(prob, max_iter=max_iter, settings=settings, progress=progress,
                     status=lambda message: say("  " + message))
    t_end = time.perf_counter()
    out["optimize_wall_s"] = res.wall_time_s
    out["compile_s"] = res.compile_time_s
    out["traces_optimize"] = S.traces() - before
    # The first iteration's progress mark comes after its gradient and its inner step were
    # compiled and run: any trace after it is a recompilation.
    out["first_iteration_s"] = marks[0][0] - t_call if marks else float("nan")
    out["final_check_s"] = t_end - marks[-1][0] if marks else float("nan")
    out["traces_during_iterations"] = marks[-1][1] - marks[0][1] if marks else 0
    out["traces_after_second_iteration"] = marks[-1][1] - marks[1][1] if len(marks) > 1 else 0
    steps = [b[0] - a[0] for a, b in zip(marks, marks[1:])]
    out["second_iteration_s"] = steps[0] if steps else float("nan")
    steady = steps[1:] or steps
    # Steady rate: the median interval after the second iteration (which may recompile).
    out["s_per_iteration"] = float(np.median(steady)) if steady else float("nan")
    out["iterations"] = len(marks)
    out["objective_initial"] = next((r["objective"] for r in res.history if r.get("accepted")),
                                    float("nan"))
    out["objective_final"] = res.final["objective"]
    out["rejected_steps"] = int(res.state.rejected)
    # Setup + this run (compiles, final check) + the remaining iterations at the steady rate.
    out["estimate_150_iterations_s"] = (res.wall_time_s + out["make_problem_s"]
                                        + max(150 - max_iter, 0) * out["s_per_iteration"])
    return out


# ----------------------------------------------------------------------------------------------
# The quick benchmark and its table


QUICK = {"sim_duration": 2.0, "scipy_duration": 2.0, "repeats": 3, "batch_sizes": (1024,),
         "batch_duration": 1.0, "chunk": 64, "gemm_n": 2048, "grad_duration": 8.0,
         "fd_pairs": 2, "opt_iter": 4, "memory_duration": 20.0, "dt": 1e-3, "scenarios": None,
         "method": None, "controllers": ("passive", "mrac"),
         "stages": ("forward", "floor", "batch", "optimization", "gradient"),
         "floor_controllers": ("passive", "sof", "mrac"), "floor_duration": 10.0}
TINY = {"sim_duration": 0.2, "scipy_duration": 0.2, "repeats": 1, "batch_sizes": (8,),
        "batch_duration": 0.2, "chunk": 8, "gemm_n": 256, "grad_duration": 1.0, "fd_pairs": 1,
        "opt_iter": 3, "memory_duration": 0.2, "dt": 2e-3, "scenarios": "watt",
        "method": "adam", "controllers": ("skyhook",), "stages": ("forward", "batch")}
"""Settings of `quick` and of its `tiny` smoke version. Either's time is mostly XLA compiling
its programs (one per ride, batch, objective and gradient; tens of seconds each on a small
machine), so the tiny one compiles two: one 0.2 s skyhook ride and one 8-design batch of them,
at 500 Hz; it times no design problem (`stages`). `controllers`: the rides and batches timed by
``ambujax bench`` (the baselines' comparison, ``benchmarks/bench_quick.py``, always times the
passive and the MRAC rides). The scripts in ``benchmarks/`` take their own smoke runs' sizes
from `TINY` (one scenario, 1 s rides at 500 Hz, Adam inner steps: an L-BFGS step compiles the
simulator's gradient again inside its line search), on the default problem."""


def _quick_scenarios(cfg):
    from . import design as D

    return None if cfg["scenarios"] is None else (D.Scenario(cfg["scenarios"], 20.0),)


def quick(tiny=False, log=None, compare=None) -> dict:
    """The short benchmark behind ``ambujax bench`` (`tiny`: a smoke version with meaningless
    figures, for tests: the rides and the batch alone, `TINY`). `log` receives a line of text per stage and per step that compiles,
    each with the time since the start. `compare` is a function like
    ``benchmarks/baselines.py``'s `compare_forward`, which times the passive and MRAC rides
    against the numpy / scipy / python-control baselines; without it, those rows have no
    baseline."""

    cfg = TINY if tiny else QUICK
    dt = cfg["dt"]
    t_start = time.perf_counter()

    def say(msg):
        if log is not None:
            log(f"[{time.perf_counter() - t_start:5.0f} s] {msg}")

    res = {"date": datetime.date.today().isoformat(), "machine": machine(),
           "versions": versions(), "tiny": bool(tiny), "settings": dict(cfg)}
    scen = _quick_scenarios(cfg)
    kinds = tuple(cfg["controllers"]) if compare is None else ("passive", "mrac")
    res["settings"]["controllers"] = kinds
    if compare is None:
        say(f"forward: one simulation each of {', '.join(kinds)}")
        res["forward"] = forward(cfg["sim_duration"], dt, cfg["repeats"], kinds, log=say)[0]
    else:
        say("forward: one MRAC and one passive simulation against their baselines")
        res["forward"] = compare(cfg["sim_duration"], dt, cfg["repeats"], kinds,
                                 ("scipy", "control"), baseline_duration=cfg["scipy_duration"])
    res["baselines"] = compare is not None
    if "floor" in cfg["stages"]:
        say("floor: the bare loop, and each ride's stages compiled on their own")
        res["floor"] = floor_table(cfg.get("floor_duration", cfg["sim_duration"]), dt,
                                   cfg["repeats"],
                                   cfg["floor_controllers"], log=say)
    say(f"batch: simulations/s at {max(cfg['batch_sizes'])} designs")
    # As a sweep runs them: on a CPU one design after another (each ride's loop one kernel),
    # elsewhere vectorized.
    import jax

    layout = "map" if jax.default_backend() == "cpu" else "vmap"
    res["batch"] = batch(cfg["batch_sizes"], ("float64",), kinds,
                         cfg["batch_duration"], dt, chunk=cfg["chunk"], repeats=cfg["repeats"],
                         gemm_n=cfg["gemm_n"], flop_check=False, log=say, layout=layout)
    if "optimization" in cfg["stages"]:
        say(f"optimization: {cfg['opt_iter']} iterations of the default problem")
        res["optimization"] = optimization(cfg["opt_iter"], cfg["grad_duration"], dt, scen,
                                           method=cfg["method"], log=say)
    if "gradient" in cfg["stages"]:
        say(f"gradient: forward, reverse-mode gradient, finite differences, "
            f"{cfg['memory_duration']:g} s memory")
        res["gradient"] = gradient(cfg["grad_duration"], dt, cfg["repeats"], cfg["fd_pairs"],
                                   scenarios=scen, memory_duration=cfg["memory_duration"],
                                   memory_remat=(False,), log=say)
    res["wall_s"] = time.perf_counter() - t_start
    say(f"done in {res['wall_s']:.4g} s")
    res["rows"] = rows(res)
    return res


def _row(quantity, ambujax, baseline, ratio, target, met, unit=""):
    return {"quantity": quantity, "ambujax": ambujax, "baseline": baseline, "ratio": ratio,
            "target": target, "met": met, "unit": unit}


def rows(res) -> list:
    """The table rows of a `quick` result."""
    f, b, g, o = res["forward"], res["batch"], res.get("gradient"), res.get("optimization")
    d = f["duration_s"]
    # The MRAC first (the target is on its ride), then the others in their order.
    kinds = sorted(res["settings"].get("controllers", ("passive", "mrac")),
                   key=lambda k: k != "mrac")
    main = kinds[0]
    pretty = {"mrac": "MRAC"}
    out = []
    if not res.get("baselines", True):  # `ambujax bench`: ambujax's own times
        for kind in kinds:
            if kind == "mrac":
                out.append(_row(f"MRAC simulation, {d:g} s at {1 / f['dt_s']:g} Hz (the ratio "
                                "to scipy RK45: python benchmarks/bench_quick.py)",
                                f["ambujax_mrac_run_s"], None, None,
                                f">= {TARGETS['forward_speedup_vs_scipy_rk45']:g}x scipy", None,
                                "s"))
            else:
                out.append(_row(f"{kind} simulation, {d:g} s at {1 / f['dt_s']:g} Hz",
                                f[f"ambujax_{kind}_run_s"], None, None, "-", None, "s"))
    sp = f.get("ratio_scipy_rk45_over_ambujax_mrac")
    if res.get("baselines", True):
        out.append(_row(f"MRAC simulation, {d:g} s at {1 / f['dt_s']:g} Hz: scipy RK45 time / "
                        "ambujax time",
                        f["ambujax_mrac_run_s"], f.get("scipy_rk45_mrac_run_s"), sp,
                        f">= {TARGETS['forward_speedup_vs_scipy_rk45']:g}x",
                        None if sp is None else sp >= TARGETS["forward_speedup_vs_scipy_rk45"],
                        "s"))
        sp = f.get("ratio_scipy_rk45_over_ambujax_passive")
        out.append(_row(f"passive simulation, {d:g} s: scipy RK45 time / ambujax time",
                        f["ambujax_passive_run_s"], f.get("scipy_rk45_passive_run_s"), sp,
                        "-", None, "s"))
        sp = f.get("ratio_control_over_ambujax_passive")
        out.append(_row(f"passive simulation, {d:g} s: python-control time / ambujax time",
                        f["ambujax_passive_run_s"],
                        f.get("control_forced_response_passive_run_s"), sp, "-", None, "s"))
    fl = res.get("floor")
    if fl is not None:
        d_fl = res["settings"].get("floor_duration", d)
        out.append(_row(f"the loop's floor: a bare lax.scan of the loop's shape, {d_fl:g} s "
                        "(ambujax.bench.floor)", fl["floor_run_s"], None, None, "-", None, "s"))
        if "bound_metrics_s" in fl:
            out.append(_row("the floor's bound: its loop with the least work a ride's metrics "
                            "need around it (drive, outputs, filters; ambujax.bench."
                            "_bound_program) / the floor", fl["bound_metrics_s"],
                            fl["floor_run_s"], fl["bound_metrics_over_floor"], "-", None, "s"))
        for kind in res["settings"].get("floor_controllers", ()):
            static = kind != "mrac"
            r = fl[f"{kind}_ride_metrics_over_floor"]
            target = TARGETS["static_ride_over_floor"]
            out.append(_row(f"{pretty.get(kind, kind)} ride, metrics only / the floor "
                            f"({fl[f'{kind}_loop_kernels_per_sample']:.3g} kernels per sample "
                            "in its loop)", fl[f"{kind}_ride_metrics_s"], fl["floor_run_s"], r,
                            f"<= {target:g}x" if static else "-",
                            (r <= target) if static else None, "s"))
    c = f[f"ambujax_{main}_compile_s"]
    out.append(_row(f"compile time, {pretty.get(main, main)} simulation (first call)", c, None,
                    None, f"<= {TARGETS['compile_s']:g} s", c <= TARGETS["compile_s"], "s"))
    if g is not None:
        gc = g["gradient_compile_s"]
        out.append(_row("compile time, design-objective gradient (first call)", gc, None, None,
                        f"<= {TARGETS['compile_s']:g} s", gc <= TARGETS["compile_s"], "s"))
    bd = b["duration_s"]
    for kind in kinds:
        for key in [k for k in b if k.startswith(f"sims_per_s_{kind}_float64_")]:
            size = int(key.rsplit("_", 1)[1])
            rate10 = b[key] * bd / 10.0  # 10-s-ride equivalent (cost is linear in samples)
            base = None
            if kind == "mrac" and f.get("scipy_rk45_mrac_run_s"):
                base = d / (10.0 * f["scipy_rk45_mrac_run_s"])
            ok = (rate10 >= TARGETS["batch_1024_f64_sims_per_s"]) if size >= 1024 else None
            what = "; baseline: the scipy RK45 loop" if base is not None else ""
            how = ("one after another" if b.get("layout") == "map" else "vectorized")
            out.append(_row(f"{kind}, {size} designs, float64, {how}: 10-s rides/s "
                            f"(measured on {bd:g} s rides, scaled{what})", rate10, base,
                            None if base is None else rate10 / base,
                            f">= {TARGETS['batch_1024_f64_sims_per_s']:g}/s", ok, "1/s"))
            gfk = f"roofline_fraction_{kind}_float64_{size}"
            if b.get("layout") == "map":  # XLA's cost analysis counts a map's body once
                continue
            out.append(_row(f"{kind}, {size} designs: achieved GFLOP/s (baseline: dgemm)",
                            b[f"GFLOPs_{kind}_float64_{size}"],
                            b[next(k for k in b if k.startswith("dgemm_"))], b[gfk], "-", None,
                            "GFLOP/s"))
    if g is not None:  # (the tiny run times the rides and the batch alone)
        r = g["ratio_gradient_over_forward"]
        out.append(_row(f"gradient of the design objective ({g['n_design_scalars']} scalars) / "
                        "one forward", g["gradient_s"], g["forward_s"], r,
                        f"<= {TARGETS['gradient_over_forward']:g}x",
                        r <= TARGETS["gradient_over_forward"], "s"))
        out.append(_row(f"central FD gradient (measured {g['fd_pairs_timed']} of "
                        f"{g['n_design_scalars']} pairs, scaled) / reverse mode",
                        g["gradient_s"], g["finite_difference_gradient_s"],
                        g["ratio_fd_over_ad_gradient"], "-", None, "s"))
        mkey = next((k for k in g if k.startswith("gradient_memory_")), None)
        if mkey is not None:
            mem = g[mkey]
            out.append(_row(f"gradient memory, {res['settings']['memory_duration']:g} s at "
                            f"{1 / res['settings']['dt']:g} Hz, no remat", mem, None, None,
                            f"<= {TARGETS['gradient_memory_20s_MB']:g} MB",
                            mem <= TARGETS["gradient_memory_20s_MB"], "MB"))
    if o is not None and g is not None:
        for label, key in (("first iteration (compiles the gradient step)", "first_iteration_s"),
                           ("second iteration (a recompilation shows here)", "second_iteration_s"),
                           ("steady s/iteration", "s_per_iteration")):
            out.append(_row(f"optimizer, {label}", o[key], None, None, "-", None, "s"))
        est = o["estimate_150_iterations_s"]
        fd150 = 150 * g["finite_difference_gradient_s"]
        out.append(_row(f"default optimization, 150 iterations (estimated from {o['iterations']}: "
                        "setup + compile + steady s/iteration; baseline 150 FD gradients)", est,
                        fd150, fd150 / est, f"<= {TARGETS['optimization_150_s']:g} s",
                        est <= TARGETS["optimization_150_s"], "s"))
        out.append(_row(f"simulator traces after the first of {o['iterations']} optimizer "
                        "iterations (recompilations)", o["traces_during_iterations"],
                        None, None, "0", o["traces_during_iterations"] == 0, ""))
    return out


def report(res, json_path=None):
    """What every benchmark script ends with: print the figures, and write them to
    `json_path` (atomically) when one is given. Returns `res`."""
    print_figures(res)
    if json_path:
        from . import io

        io.write_json(json_path, res)
    return res


def print_figures(res, file=None):
    """Print a flat dict of figures, one ``key value`` line each."""
    width = max((len(k) for k in res), default=0) + 2
    for k, v in res.items():
        if isinstance(v, float):
            text = f"{v:.4g}"
        elif isinstance(v, (dict, list, tuple)):
            text = json.dumps(v, default=str)
        else:
            text = str(v)
        print(f"{k:{width}s}{text}", file=file)


def _fmt(v):
    """A table cell: the command line's number format (`ambujax.cli._common.shown`: 4
    significant figures; None as ``-``)."""
    from .cli._common import shown

    return shown(v)[0]


def table(res) -> str:
    """The result of `quick` as a Markdown table."""
    head = ["quantity", "ambujax", "baseline", "ratio", "target", "met"]
    lines = ["| " + " | ".join(head) + " |", "|---|---:|---:|---:|---|---|"]
    for r in res["rows"]:
        unit = f" {r['unit']}" if r["unit"] else ""
        amb = _fmt(r["ambujax"]) + (unit if r["ambujax"] is not None else "")
        base = _fmt(r["baseline"]) + (unit if r["baseline"] is not None else "")
        ratio = _fmt(r["ratio"]) + ("x" if r["ratio"] is not None else "")
        met = "-" if r["met"] is None else ("yes" if r["met"] else "NO")
        lines.append(f"| {r['quantity']} | {amb} | {base} | {ratio} | {r['target']} | {met} |")
    v = res["versions"]
    lines.append("")
    base = (f"baselines: scipy {v.get('scipy')}, python-control {v.get('control')}, numpy "
            f"{v.get('numpy')}" if res.get("baselines") else
            "the rides' baselines not run (python benchmarks/bench_quick.py runs them)")
    lines.append(f"{res['date']}, {res['machine']}; {base}; "
                 f"benchmark wall time {_fmt(res['wall_s'])} s"
                 + (" (tiny: figures meaningless)" if res["tiny"] else ""))
    return "\n".join(lines)
