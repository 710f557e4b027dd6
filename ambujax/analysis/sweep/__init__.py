"""Sweeps of a ride over a grid or a Latin-hypercube sample of any parameters.

A sweep evaluates one **case** — a road, a speed, a load, a controller, a duration and a sample
interval (`Case`) — at many **points**, each point giving values to the sweep's **axes**
(`Axis`). Every point is one closed-loop simulation (`ambujax.simulate`); what comes back per
point are the scalar comfort and hardware metrics of `ambujax.ride_metrics`, the commanded peak
force, the normalized constraint margins and a status. The result is an `xarray.Dataset`.

**Axes.** An axis name is one of

* ``"speed"``: the vehicle speed (m/s);
* ``"added_mass"``: a point mass (kg, ≥ 0) added to the compartment *at its centre of gravity*
  (that of the compartment with the case's load), through `ambujax.params.with_payload`; the
  controller is not told (as the optimizer's Table 5 load);
* a path into `ambujax.Params`, e.g. ``"air_spring.volume"`` (V0, m³), ``"air_spring.damping"``
  (C_a, N s/m), ``"suspension.k_front"`` (N/m), ``"motor.peak_force"`` (N); units are those of
  the field (SI, `ambujax.params.field_info`). This covers the hardware variables of the default
  design space. A swept parameter changes the vehicle *and* the parameters a model-based
  controller is designed on (a point is a different vehicle, designed for as the optimizer
  does); the load (`Case.load`, ``added_mass``) is never known to the controller;
* a tunable of the case's controller, ``"NAME.FIELD"`` (declared with the controller, see
  `ambujax.controllers.registry`): ``"mrac.lam"`` (rad/s), ``"mrac.gamma_x"``,
  ``"skyhook.gain"`` (N s/m), ``"lqr.force_scale"`` (N), ``"pole.omega"`` (rad/s), ...; the
  other tunables keep the values of the case's design, or else their declared defaults.

Every axis value is a scalar. For an array-valued variable (``mrac.lam`` has shape (3,),
``mrac.k_ff`` (3, 6 + 2N) with N preview lags) the scalar is **broadcast to every entry**;
append an index to sweep one entry only, the others keeping their case values:
``"mrac.lam[1]"`` (pitch), ``"mrac.k_ff[0,3]"``, ``"pole.omega[2]"``. Unknown names raise
`ValueError` listing the valid kinds before anything is computed; so do non-physical values (a
negative volume, a zero speed): every parameter value is checked with `ambujax.params.validate`
on the case's vehicle (grid: each value of each axis; Latin hypercube: the two bounds of each
axis). Values outside the optimizer's bounds are allowed.

**Methods.** ``"grid"``: the Cartesian product of the axes' values; the result's dimensions are
named after the axes (in order) and carry their values as coordinates. ``"lhs"``: `samples`
points of a seeded Latin hypercube over the axes' ``[lower, upper]`` ranges (linear or log
scale): each axis's range is cut into `samples` equal strata (equal in log for a log axis) and
every stratum is hit exactly once per axis; the dimension is ``sample`` and each axis is a
coordinate along it.

**Outputs** per point (data variables, every one with ``units`` and ``long_name``): the scalar
metrics of `ambujax.ride_metrics` (``a_w``, ``a_w_head``, ``vdv``, ``mtvv``, ``crest_factor``,
``peak_acc``, ``max_stroke``, ``max_force``, ``max_speed``, ``rms_force``), ``max_force_cmd``
(largest |commanded| motor force, N), the margins ``margin_force`` = 1 − max_force_cmd /
peak_force, ``margin_stroke`` = 1 − max_stroke / stroke_limit, ``margin_speed`` = 1 − max_speed /
max_speed and ``margin_rms_force`` = 1 − rms_force / continuous_force (limits from the point's
``params.motor``; the same constraints as `ambujax.analysis.optimize.Problem.evaluate`,
unsmoothed; a margin ≥ 0 means the limit holds; the optimizer applies the r.m.s. one on random
roads only, it is reported for every road), ``status`` (int: one of
`ambujax.simulation.STATUS_CODES`, the point's `ambujax.simulation.ride_status`: a point
whose vehicle never moves, such as a feature beyond the ride's distance, is
``STATUS_UNEXCITED``) and ``reason`` (its `ambujax.simulation.status_message`).
Every metric and margin of a failed point is NaN (in the
NetCDF and the CSV alike), never a number that reads as a result, and its ``reason`` says why;
the other points are not affected.

**Chunks.** The points are evaluated by one jitted, vmapped function in chunks of equal size (the
last chunk is padded by repeating its last point, and the padding is dropped), so the function is
compiled once for the whole sweep. Only the per-point scalars leave the compiled function; the
trajectories stay inside it. The chunk size is `chunk_size`, or else what fits a memory budget
(`memory_budget` bytes, default `default_memory_budget`: a quarter of the physical memory, or of
the accelerators' memory) at an estimated 4x the bytes of one point's trajectory (from
`jax.eval_shape`); it is rounded up to a multiple of the number of devices.

**Sharding.** Each chunk's point axis is sharded over `devices` (default ``jax.devices()``) with a
`jax.sharding.NamedSharding` over a 1-D `jax.sharding.Mesh` (axis ``"points"``); the case's
vehicle, road and controller are replicated. The compiled function is a `jax.shard_map` of the
per-point function, vmapped over each device's points, so each device evaluates only its own
points, with no communication between devices. (On the CPU the points of a device are
evaluated one at a time, `jax.lax.map`: faster there, because a ride alone runs its loop as one
kernel, and safe from a deadlock of jaxlib 0.10's batched CPU LAPACK kernels that a user's
controller could call; see `sweep`'s `micro_batch`.) Try it on one machine with virtual CPU devices:
``XLA_FLAGS=--xla_force_host_platform_device_count=4`` (set before JAX is imported).

**Several processes** (hosts, or processes on one machine): in every process call
``jax.distributed.initialize(...)`` *before importing ambujax* (importing it creates arrays,
which starts JAX's backends; on the CPU the collectives go through gloo,
``jax_cpu_collectives_implementation``), then run the *same* script with the same sweep in
every process. ``jax.devices()`` then lists the devices of all processes and the mesh spans
them all; every process builds the same point table (it is deterministic, seeds included) and
feeds only its local shard of each chunk (`jax.make_array_from_callback` asks each process for
the shards of its own devices); the per-point results are gathered to every process
(``multihost_utils.process_allgather``). What may differ between hosts is decided by process 0
and sent to the others (``multihost_utils.broadcast_one_to_all``): its chunk size (from its
memory budget, or its checkpoint folder's manifest) is used by all; only process 0 reads and
writes checkpoints and files (`save` does nothing on the other processes), telling the others
for each chunk whether it loaded it, and its values, so that every process computes the same
chunks. `checkpoint_dir` need only be visible to process 0 (the others check the folder rules
on their own view of it, if any). ``tests/analysis/test_distributed.py`` runs a sweep as two
processes joined over the loopback, one CPU device each, with different memory budgets and
process 0 writing its checkpoints late, and checks both against the same sweep in one process
(to 1e-12), the chunk size, the rerun loading every chunk on both, and that process 1 writes
nothing; ``benchmarks/bench_processes.py`` times it.

**Checkpoints and resume.** With `checkpoint_dir`, every completed chunk is written atomically
as an NPZ archive (`ambujax.io.recorder.save_checkpoint`: no pickle), next to ``sweep.json``, the
run manifest, which holds the fingerprint of the sweep's definition
(`ambujax.io.recorder.config_hash` of the case, the design, the base parameters, the method and
every point's values) and the chunk size. The folder rules (`ambujax.io.recorder.open_run_folder`):

- Running the *same* sweep again with the same folder resumes without being asked: it loads the
  completed chunks and computes only the others (an interrupted sweep resumes; the results are
  identical to an uninterrupted run). A sweep's chunks are pure results of its definition, with
  no history to lose, so resuming is always safe; there is no `resume` switch.
- A *different* sweep into a folder that holds a sweep (``sweep.json`` or ``chunk_*`` files) is
  refused with a `ValueError` naming both fingerprints' short forms; `overwrite=True` (CLI:
  ``--overwrite``) first moves the earlier sweep's files into
  ``checkpoint_dir/previous-<UTC time>/`` (the CLI moves everything it wrote into
  ``OUT/previous-<UTC time>/``); nothing is deleted.
- A chunk file that can't be used (truncated, empty, garbage, another sweep's) is renamed
  ``chunk_NNNNNN.npz.damaged-<UTC time>`` with a warning and computed again.

**Progress** is shown on stderr (points done / total, points per second, estimated time left);
``progress=False`` turns it off, a callable ``progress(done, total)`` receives the counts
instead.

**Files.** `save` writes NetCDF 3 (``engine="scipy"``; ``reason`` is stored as characters, and
``status`` carries CF ``flag_values`` / ``flag_meanings``) and CSV (one row per point), both
atomically. `plot_heatmap` draws a metric over two axes with the constraint boundaries.
"""

from .config import from_config as from_config
from .config import load_config as load_config
from .dataset import MARGINS as MARGINS
from .dataset import save as save
from .dataset import sweep_outputs as sweep_outputs
from .plan import METHODS as METHODS
from .plan import Axis as Axis
from .plan import Case as Case
from .run import chunk_traces as chunk_traces
from .run import default_memory_budget as default_memory_budget
from .run import sweep as sweep
from ...report.heatmap import plot_heatmap as plot_heatmap
