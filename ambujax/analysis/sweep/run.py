"""Running a sweep: the per-point function, chunks sized to memory, sharding over devices,
checkpoints and resume, progress, and the result as an `xarray.Dataset`.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ... import _checks as C
from ... import _xla
from ... import params as P
from ... import controllers as _controllers
from ... import validation as _validation
from ...design import ride_outputs
from ...io.progress import Progress
from ...simulation import STATUS_CODES, STATUS_OK, STATUS_WORDS, simulate, status_message


from .plan import (METHODS, Case, _as_axes, _base, _Base, _check_values, _design_values, _points,
                   _resolve_axis, _set, _settings, _Static)
from .dataset import _info, _is_writer, _outputs

MESH_AXIS = "points"
"""Name of the mesh axis the points are sharded over."""
_ESTIMATE_FACTOR = 4
"""Bytes of one point's working set per byte of its trajectory (the stacked scan history, its
drive terms and the recomputed outputs live at once): a deliberate overestimate."""
_MEMORY_FRACTION = 0.25


# ------------------------------------------------------------------------------------------------
# The per-point function
# ------------------------------------------------------------------------------------------------


def _add_mass_at_cg(params: P.Params, mass) -> P.Params:
    """Append a payload slot of `mass` (kg) at the current compartment CG."""
    c = params.compartment
    comp = P.compartment_rigid_body(params)
    xc, yc = P.avi_centre(params)
    return P.with_payload(params, jnp.concatenate([c.payload_mass, jnp.reshape(mass, (1,))]),
                          jnp.concatenate([c.payload_dx, jnp.reshape(comp.x - xc, (1,))]),
                          jnp.concatenate([c.payload_dy, jnp.reshape(comp.y - yc, (1,))]))


def _point_ride(static: _Static, base: _Base, x: dict):
    """(ride params, road, controller, speed) of one point with axis values `x` (name -> 0-d)."""
    p = base.params
    settings = dict(base.settings)
    speed, added = base.speed, None
    for ax in static.axes:
        v = x[ax.name]
        if ax.kind == "param":
            p = P.set_path(p, ax.target, _set(P.get_path(p, ax.target), ax.index, v))
        elif ax.kind == "controller":
            settings[ax.target] = _set(settings[ax.target], ax.index, v)
        elif ax.kind == "speed":
            speed = v
        else:
            added = v
    # Designed on the point's nominal vehicle, as `DesignSpace.controller` does.
    ctrl = _controllers.get(static.controller).make(p, settings)
    ride = P.load_case(static.load, p)
    if added is not None:
        ride = _add_mass_at_cg(ride, added)
    return ride, base.road, ctrl, speed


def _point_trajectory(static: _Static, base: _Base, x: dict):
    ride, road, ctrl, speed = _point_ride(static, base, x)
    return simulate(ride, road, ctrl, speed=speed, duration=static.duration, dt=static.dt)


def _point(static: _Static, base: _Base, x: dict) -> dict:
    """Every per-point output (0-d arrays) of one point."""
    ride, road, ctrl, speed = _point_ride(static, base, x)
    traj = simulate(ride, road, ctrl, speed=speed, duration=static.duration, dt=static.dt)
    out = ride_outputs(traj, ride)  # a failed point: every metric NaN, its status says why
    return {k: out[k] for k in _outputs()}


def chunk_traces() -> int:
    """How many times the chunk function has been traced (compiled) in this process: once per
    sweep structure (axis names, controller, load, duration, dt, chunk size), however many
    chunks (counted by `equinox.debug.assert_max_traces`)."""
    return eqx.debug.get_num_traces(_chunk)




@_xla.jit
@eqx.debug.assert_max_traces(max_traces=None)
def _chunk(static: _Static, mesh, micro_batch, base: _Base, x: dict) -> dict:
    """The outputs of a chunk of points `x` (name -> (c,)), sharded over `mesh`.

    `jax.shard_map` runs the per-point function on each device's own points: XLA's partitioner
    would otherwise gather the batch around the batched linear solves (every device computing
    every point, with collectives between them). Each device vmaps over all its points, or over
    `micro_batch` points at a time (`jax.lax.map`)."""
    spec = jax.sharding.PartitionSpec(MESH_AXIS)

    def local(b, xs):
        def one(xi):
            return _point(static, b, xi)

        if micro_batch is None:
            return jax.vmap(one)(xs)
        return jax.lax.map(one, xs, batch_size=None if micro_batch == 1 else micro_batch)

    # check_vma=False: the simulator's scans start from device-invariant carries (zeros) that
    # become device-varying; the check would ask for casts the computation does not need.
    return jax.shard_map(local, mesh=mesh, in_specs=(jax.sharding.PartitionSpec(), spec),
                         out_specs=spec, check_vma=False)(base, x)


# ------------------------------------------------------------------------------------------------
# Chunks and devices
# ------------------------------------------------------------------------------------------------


def default_memory_budget(devices=None) -> int:
    """Bytes a sweep may use for one chunk: a quarter of the accelerators' memory (summed over
    `devices`, from ``device.memory_stats()``) or, on CPU, of the physical memory
    (``os.sysconf``); 2 GiB where neither is known."""
    devices = list(jax.devices() if devices is None else devices)
    limits = []
    for d in devices:
        try:
            stats = d.memory_stats()
        except Exception:  # noqa: BLE001 - backends without memory statistics
            stats = None
        if stats and stats.get("bytes_limit"):
            limits.append(int(stats["bytes_limit"]))
    if limits and len(limits) == len(devices) and devices[0].platform != "cpu":
        return int(_MEMORY_FRACTION * sum(limits))
    try:
        phys = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        phys = 8 * 2 ** 30
    return int(_MEMORY_FRACTION * phys)


def _bytes_per_point(static: _Static, base: _Base, x0: dict) -> int:
    shapes = jax.eval_shape(lambda b, x: _point_trajectory(static, b, x), base, x0)
    leaves = jax.tree_util.tree_leaves(shapes)
    nbytes = sum(int(np.prod(s.shape)) * np.dtype(s.dtype).itemsize for s in leaves)
    return max(1, _ESTIMATE_FACTOR * nbytes)


def _choose_chunk(static, base, pts, n, chunk_size, memory_budget, devices) -> int:
    """Points per compiled call: `chunk_size`, or what fits the memory budget; at most the
    number of points, rounded up to a multiple of the device count."""
    n_dev = len(devices)
    if chunk_size is not None:
        if isinstance(chunk_size, bool) or int(chunk_size) != chunk_size or chunk_size < 1:
            raise ValueError(f"chunk_size = {chunk_size!r} must be a positive integer.")
        c = min(int(chunk_size), n)
    else:
        budget = default_memory_budget(devices) if memory_budget is None else int(memory_budget)
        x0 = {k: jnp.asarray(v[0]) for k, v in pts.items()}
        c = int(min(n, max(1, budget // _bytes_per_point(static, base, x0))))
    return -(-c // n_dev) * n_dev


def _micro_batch(micro_batch, devices, chunk) -> int | None:
    """Points per vmapped call on each device (None: all of the device's points at once).

    Default: all, except on the CPU, where it is 1. Two reasons: on a CPU a ride run alone is
    faster per design than the same rides vectorized — alone, its closed loop is one kernel
    (`ambujax._xla.LOOP_KERNEL_BYTES`), vectorized it is not (`benchmarks/README.md`, issue 17);
    and jaxlib 0.10's batched CPU LAPACK kernels, run by several device programs at once, can
    wait for each other for ever (seen with 2 and 4 virtual devices on 2 cores) — the built-in
    controllers' rides no longer call LAPACK (`ambujax._linalg.solve`), but a user's controller
    may."""
    if micro_batch is not None:
        per_device = chunk // len(devices)
        return None if int(micro_batch) >= per_device else int(micro_batch)
    if devices[0].platform == "cpu":
        return 1
    return None


def _put(host: np.ndarray, sharding):
    """A global array from a host array every process holds in full (each feeds its shards)."""
    host = np.array(host, copy=True)  # (np.ascontiguousarray would make a 0-d array 1-d)
    return jax.make_array_from_callback(host.shape, sharding, lambda idx: host[idx])


def _to_host(arr) -> np.ndarray:
    if getattr(arr, "is_fully_addressable", True):
        return np.asarray(arr)
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(arr, tiled=True))


def _spans_processes(devices) -> bool:
    """Whether `devices` belong to several processes (a sweep run by all of them together)."""
    return len({d.process_index for d in devices}) > 1


def _from_writer(tree, spans: bool):
    """`tree` (a pytree of numpy arrays of the same shapes on every process) as process 0
    holds it, on every process (`multihost_utils.broadcast_one_to_all`), when the sweep
    `spans` several processes; else `tree` itself. Every process must call it at the same
    point of the sweep."""
    if not spans:
        return tree
    from jax.experimental import multihost_utils

    return multihost_utils.broadcast_one_to_all(tree)


# ------------------------------------------------------------------------------------------------
# Checkpoints
# ------------------------------------------------------------------------------------------------

_MANIFEST = "sweep.json"


def _load_chunk(path: Path, c: int, chash: str, i: int, spans: bool) -> dict | None:
    """Chunk `i`'s outputs from its checkpoint `path`, or None (no file, or one that can't be
    used: renamed aside, to be computed again).

    A sweep that `spans` several processes: process 0 alone reads the file and sends every
    process whether it loaded the chunk and its values (`_from_writer`), so that all of them
    compute the same chunks (a process computing a chunk the others loaded would wait for them
    for ever)."""
    from ...io import recorder

    out = None
    if (_is_writer() or not spans) and path.exists():
        try:
            out, _ = recorder.load_checkpoint(path, _template(c),
                                              expect_meta={"sweep_hash": chash, "chunk": i})
        except ValueError as e:  # damaged, or not this sweep's chunk: compute it again
            out = None
            if _is_writer():
                recorder.set_aside_damaged(path, e, "computing the chunk again")
        else:
            out = {k: np.asarray(v) for k, v in out.items()}
    if not spans:
        return out
    zeros = {k: np.zeros(t.shape, t.dtype) for k, t in _template(c).items()}
    got = _from_writer({"loaded": np.int32(out is not None),
                        "out": zeros if out is None else out}, spans)
    return {k: np.asarray(v) for k, v in got["out"].items()} if int(got["loaded"]) else None


def _chunk_path(folder: Path, i: int) -> Path:
    return folder / f"chunk_{i:06d}.npz"


def _template(c: int) -> dict:
    f = jnp.result_type(float)
    return {k: jax.ShapeDtypeStruct((c,), jnp.int32 if k == "status" else f)
            for k in _outputs()}


def _layout():
    from ...io import recorder

    return recorder.RunLayout(
        kind="sweep", manifest=_MANIFEST, entries=(_MANIFEST, "chunk_*"),
        resume_hint="rerun the same sweep (same definition) into it, which resumes")


def _out_layout():
    """The files `ambujax sweep --out DIR` writes into DIR (its chunks go to DIR/checkpoints)."""
    from ...io import recorder

    return recorder.RunLayout(
        kind="sweep", manifest=f"checkpoints/{_MANIFEST}",
        entries=("sweep.nc", "sweep.csv", "heatmap_*.png", "checkpoints"),
        resume_hint="rerun the same sweep config with the same --out, which resumes")


def _open_checkpoints(folder, chash, chunk_size, user_chunk, n_dev, n_points, overwrite=False,
                      locks=None):
    """The chunk size to use, after applying the run-folder rules to `folder` (resume the same
    sweep, refuse another one unless `overwrite`), taking its run lock (appended to `locks`,
    for the caller to release; only the writing process locks) and writing a new sweep's
    manifest."""
    from ...io import recorder

    folder = Path(folder)
    recorder.check_run_folder(folder, _layout(), chash, overwrite=overwrite, resume_same=True)
    if _is_writer() and locks is not None:
        locks.append(recorder.RunLock(folder).acquire())
    mode, rec = recorder.open_run_folder(
        folder, _layout(), chash, overwrite=overwrite, resume_same=True,
        manifest_extra={"sweep_hash": chash, "chunk_size": chunk_size, "n_points": n_points},
        writer=_is_writer())
    if mode == "fresh":
        return chunk_size
    saved = rec.get("chunk_size")
    if isinstance(saved, bool) or not isinstance(saved, int) or saved < 1:
        raise ValueError(f"{folder / _MANIFEST} has chunk_size {saved!r}, not a positive integer; "
                         "rerun with overwrite=True (CLI: --overwrite), which moves this sweep "
                         "aside.")
    if user_chunk is not None and saved != chunk_size:
        raise ValueError(f"checkpoint_dir {folder} was written with chunk_size {saved}, "
                         f"this run asks for {chunk_size}; omit chunk_size (the saved one "
                         "is used), use another folder, or start over with overwrite=True "
                         "(CLI: --overwrite).")
    if saved % n_dev:
        raise ValueError(f"checkpoint_dir {folder} was written with chunk_size {saved}, "
                         f"which does not split over {n_dev} devices; resume on a device "
                         "count that divides it, or use another folder.")
    return saved


# ------------------------------------------------------------------------------------------------
# The sweep
# ------------------------------------------------------------------------------------------------


def _definition(case: Case, design: dict, base: _Base, method: str, pts: dict,
                layout: dict) -> dict:
    params = {jax.tree_util.keystr(k).lstrip("."): np.asarray(v).tolist()
              for k, v in jax.tree_util.tree_flatten_with_path(base.params)[0]}
    c = dataclasses.asdict(case)
    c["design"] = None if case.design is None else str(case.design) if isinstance(
        case.design, (str, os.PathLike)) else "dict"
    return {"format": "ambujax-sweep", "version": 1, "case": c,
            "design": {k: np.asarray(v).tolist() for k, v in sorted(design.items())},
            "params": params, "method": method, "dims": list(layout["dims"]),
            "shape": list(layout["shape"]),
            "points": {k: np.asarray(v).tolist() for k, v in pts.items()}}


def sweep(case: Case, axes, *, method: str = "grid", samples: int | None = None, seed: int = 0,
          params: P.Params | None = None, chunk_size: int | None = None,
          memory_budget: int | None = None, checkpoint_dir=None, overwrite: bool = False,
          progress: bool | Callable = True, devices=None, micro_batch: int | None = None):
    """Evaluate `case` at every point of a grid or a Latin hypercube over `axes`.

    **Arguments:**

    - `case`: the shared ride (`Case`).
    - `axes`: a list of `Axis`, or a dict name -> list of values (a grid) or name -> `Axis`.
    - `method`: ``"grid"`` (Cartesian product) or ``"lhs"`` (Latin hypercube of `samples`
      points, seeded by `seed`).
    - `params`: the nominal vehicle (default the paper's `ambujax.Params()`), before the design,
      the load and the axes are applied.
    - `chunk_size`: points per compiled call (rounded up to a multiple of the device count);
      default: what fits `memory_budget` bytes (default `default_memory_budget`).
    - `checkpoint_dir`: folder for completed chunks (see "Checkpoints and resume" in the
      module docstring): a rerun of the same sweep resumes; a folder holding another sweep is
      refused with a `ValueError`, unless `overwrite`.
    - `overwrite`: start afresh even though `checkpoint_dir` holds a sweep (the same or
      another), after moving its files (``sweep.json``, ``chunk_*``) into
      ``checkpoint_dir/previous-<UTC time>/`` (renamed, never deleted).
    - `progress`: show progress on stderr (True), not at all (False), or a callable
      ``progress(done, total)`` called after every chunk.
    - `devices`: the devices to shard each chunk over (default ``jax.devices()``).
    - `micro_batch`: points per vmapped call on each device; default all of them, except on the
      CPU, where it is 1 (a CPU runs rides one at a time faster, and batched CPU LAPACK kernels
      in a user's controller can deadlock when several device programs run them at once).
      Results are the same either way, to rounding.

    **Returns:** an `xarray.Dataset` (see the module docstring for its variables). Its attrs
    hold the definition (JSON), its hash, the chunk size, the number of chunks loaded from
    checkpoints and computed, the number of failed points and the wall time. A
    `checkpoint_dir` is locked for the sweep's life (`ambujax.io.recorder.RunLock`): a second
    process sweeping into it is refused with a `ValueError`.
    """
    locks = []  # the run lock `_open_checkpoints` takes, once the folder rules allow the run
    try:
        return _sweep(case, axes, method=method, samples=samples, seed=seed, params=params,
                      chunk_size=chunk_size, memory_budget=memory_budget,
                      checkpoint_dir=checkpoint_dir, overwrite=overwrite, progress=progress,
                      devices=devices, micro_batch=micro_batch, locks=locks)
    finally:
        for lock in locks:
            lock.release()


def _sweep(case: Case, axes, *, method, samples, seed, params, chunk_size, memory_budget,
           checkpoint_dir, overwrite, progress, devices, micro_batch, locks):
    """`sweep`; the run lock of its checkpoint folder, once taken, is appended to `locks`."""
    import xarray as xr

    t_start = time.perf_counter()
    if not isinstance(case, Case):
        raise TypeError(f"case must be an ambujax.analysis.sweep.Case, got {type(case).__name__}.")
    # The settings first, all before any compute.
    if not (progress is True or progress is False or progress is None or callable(progress)):
        raise ValueError(f"progress must be True, False or a callable, got {progress!r}.")
    if micro_batch is not None:
        C.integer("micro_batch", micro_batch, low=1,
                  fix="None evaluates every point of a device at once")
    seed = C.integer("seed", seed, low=0)
    for name, v in (("samples", samples), ("chunk_size", chunk_size),
                    ("memory_budget", memory_budget)):
        if v is not None:
            C.integer(name, v, low=1)
    if checkpoint_dir is not None and Path(checkpoint_dir).exists() \
            and not Path(checkpoint_dir).is_dir():
        raise ValueError(f"checkpoint_dir {checkpoint_dir} is a file, not a folder; give a folder "
                         "for the chunk checkpoints.")
    axes = _as_axes(axes)
    base_params = P.Params() if params is None else params
    design = _design_values(case.design, case.controller)
    settings = _settings(design, case.controller)
    specs = tuple(_resolve_axis(a.name, case, base_params, settings) for a in axes)
    if method not in METHODS:
        raise ValueError(f"method {method!r} is unknown; choose 'grid' or 'lhs'.")
    base = _base(case, params, design)
    # The case's own ride through the validation layer (the dt rule on its vehicle, the speed);
    # each point's vehicle is checked by the rules again inside the compiled sweep (a point that
    # breaks one fails with its reason).
    _validation.check_speed(case.speed)
    _validation.check_dt(P.load_case(case.load, base.params), "isolated", case.dt)
    pts, layout = _points(axes, method, samples, seed)
    for a, spec in zip(axes, specs):
        check = (pts[a.name] if method == "grid" else np.array([a.lower, a.upper]))
        _check_values(spec, check, case, base)
    static = _Static(axes=specs, controller=case.controller, load=case.load,
                     duration=float(case.duration), dt=float(case.dt))
    n = int(np.prod(layout["shape"]))

    devices = list(jax.devices() if devices is None else devices)
    n_dev = len(devices)
    c = _choose_chunk(static, base, pts, n, chunk_size, memory_budget, devices)

    from ...io import recorder

    definition = _definition(case, design, base, method, pts, layout)
    chash = recorder.config_hash(definition)
    folder = None if checkpoint_dir is None else Path(checkpoint_dir)
    if folder is not None:
        c = _open_checkpoints(folder, chash, c, chunk_size, n_dev, n, overwrite, locks)
    # Several processes: process 0's chunk size (its memory, its checkpoint folder) for all.
    spans = _spans_processes(devices)
    c = int(_from_writer(np.int32(c), spans))
    n_chunks = -(-n // c)

    micro = _micro_batch(micro_batch, devices, c)
    mesh = jax.sharding.Mesh(np.asarray(devices), (MESH_AXIS,))
    sharded = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(MESH_AXIS))
    replicated = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    base_dev = jax.tree_util.tree_map(lambda a: _put(np.asarray(a), replicated), base)

    bar = None
    if progress is True:
        bar = Progress(n, "sweep", unit="points", every=1)
        report = None
    elif progress is False or progress is None:
        report = None
    else:
        report = progress

    names = _outputs()
    results = {k: np.empty(n_chunks * c, np.int32 if k == "status" else float) for k in names}
    loaded = computed = computed_points = 0
    t_compute = None
    for i in range(n_chunks):
        lo, hi = i * c, min((i + 1) * c, n)
        path = None if folder is None else _chunk_path(folder, i)
        out = None if path is None else _load_chunk(path, c, chash, i, spans)
        if out is not None:
            loaded += 1
        if out is None:
            idx = np.minimum(np.arange(lo, lo + c), n - 1)  # pad by repeating the last point
            x = {k: _put(v[idx], sharded) for k, v in pts.items()}
            t_compute = time.perf_counter() if t_compute is None else t_compute
            res = _chunk(static, mesh, micro, base_dev, x)
            out = {k: _to_host(res[k]) for k in names}
            computed += 1
            computed_points += hi - lo
            if path is not None and _is_writer():
                recorder.save_checkpoint(path, out, {"sweep_hash": chash, "chunk": i,
                                                     "first_point": lo, "stop_point": hi})
        for k in names:
            results[k][lo:lo + c] = out[k]
        if bar is not None:
            elapsed = 0.0 if t_compute is None else time.perf_counter() - t_compute
            rate = computed_points / elapsed if elapsed > 0 else 0.0
            bar.update(hi, f"{rate:.3g} points/s  ETA {(n - hi) / rate:.0f} s" if rate > 0
                       else "loaded from checkpoints")
        elif report is not None:
            report(hi, n)
    if bar is not None:
        bar.close()
    results = {k: v[:n] for k, v in results.items()}

    dims, shape = layout["dims"], layout["shape"]
    data = {}
    for k in names:
        unit, long = _info(k)
        attrs = {"units": unit, "long_name": long}
        if k == "status":
            attrs = {"units": "1", "long_name": "outcome of the simulation",
                     "flag_values": np.asarray(STATUS_CODES, np.int32),
                     "flag_meanings": " ".join(STATUS_WORDS[s] for s in STATUS_CODES)}
        data[k] = (dims, results[k].reshape(shape), attrs)
    reasons = np.asarray([status_message(s) for s in results["status"]], dtype=str)
    data["reason"] = (dims, reasons.reshape(shape),
                      {"units": "1", "long_name": "meaning of status (ok, or why the point "
                                                  "failed)"})
    coords = {}
    if method == "grid":
        for a in axes:
            unit, long = _info(a.name)
            coords[a.name] = (a.name, layout["coords"][a.name], {"units": unit,
                                                                 "long_name": long})
    else:
        coords["sample"] = ("sample", np.arange(n), {"units": "1",
                                                     "long_name": "Latin-hypercube sample"})
        for a in axes:
            unit, long = _info(a.name)
            coords[a.name] = ("sample", pts[a.name], {"units": unit, "long_name": long,
                                                      "lower": a.lower, "upper": a.upper,
                                                      "scale": a.scale})
    n_failed = int(np.sum(results["status"] != STATUS_OK))
    from ... import __version__

    attrs = {
        "title": "ambujax sweep", "method": method, "road": case.road,
        "road_random": int(case.road.strip().lower().startswith("iso8608")),
        "speed": case.speed, "speed_units": "m/s", "load": case.load,
        "controller": case.controller, "duration": case.duration, "dt": case.dt,
        "time_units": "s", "n_points": n, "n_failed": n_failed, "chunk_size": c,
        "n_chunks": n_chunks, "chunks_loaded": loaded, "chunks_computed": computed,
        "devices": n_dev, "micro_batch": 0 if micro is None else micro,
        "wall_time_s": time.perf_counter() - t_start,
        "sweep_hash": chash,
        "definition": json.dumps({k: v for k, v in definition.items() if k != "points"},
                                 sort_keys=True),
        "ambujax_version": __version__,
    }
    if method == "lhs":
        attrs["seed"] = int(seed)
    return xr.Dataset(data, coords=coords, attrs=attrs)


