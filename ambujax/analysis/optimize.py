"""Constrained design optimization through the whole closed-loop simulation.

The problem — design space, scenarios, objective and constraints — is defined in
`ambujax.design` (`ambujax.design.evaluate`: the one evaluation pipeline every tool uses); this
module minimizes it. Stability: a trial design whose simulation is not finite or diverges in any
scenario is rejected (see below), and the final design is re-simulated and its status checked.

**Method.** An augmented Lagrangian for inequality constraints,
``L = J + Σ [max(0, λ + μ g)² − λ²] / (2μ)``, minimized over the unconstrained design vector by
Adam (optax; the default) or by L-BFGS with a zoom line search (strong Wolfe conditions;
`optax.lbfgs`); every `inner` iterations the multipliers are updated, ``λ ← max(0, λ + μ g)``, and
the penalty ``μ`` grows when the worst violation has not shrunk by `shrink`. A trial step whose
objective, constraints or gradient are not finite, or whose simulation failed in any scenario,
is rejected: the previous iterate and optimizer state are restored and the step size halved.
The answer is the best iterate (lowest objective) that met every true constraint in every
scenario, with the problem's required margin (`ambujax.design.Problem.margin`); at the end the
true (unsmoothed) constraints are checked again by re-simulation. Adam's step size decays by
`ALSettings.lr_decay` per iteration and can rise over a warm-up (`ALSettings.warmup`), which a
good start needs: Adam's first steps move every coordinate by about the step size.

**Starts.** `optimize(..., starts=[z_1, z_2, ...])` screens several starting designs before the
first iteration (`screen_starts`: one evaluation each, with the function the iterations use, so
no extra compilation) and starts from the best: the feasible one (every true limit held in every
scenario, with the required margin) with the lowest objective, or, if none is feasible, the one whose worst constraint is
least violated. A design file names its starts with ``[optimize] start`` (earlier runs'
``design.toml``, `start_designs`); the screening is kept in ``starts.json`` and in
``Result.final["starts"]``. The
run lasts `max_iter` iterations, or, with `ALSettings.patience`, until the best feasible
objective has not improved by `ALSettings.rel_tol` (relative) for that many iterations
(``Result.final["stop"]``: ``"converged"`` or ``"max_iter"``).

**Recorder and resume.** Every iteration appends the design, objective, constraints and
multipliers to a JSON-lines log; the full optimizer state is checkpointed atomically at the start
and every `checkpoint_every` iterations (NPZ, no pickle). `optimize(..., resume=True)` continues
from the last good checkpoint and ends with the same result as an uninterrupted run, bit for bit
(float64). The folder `out` holds one run (`ambujax.io.recorder.open_run_folder`):

- A new run writes ``run.json`` (the run manifest: the fingerprint `ambujax.io.recorder.config_hash`
  of the configuration and settings) before anything else.
- A new run into a folder that holds a run (``run.json``, a non-empty ``log.jsonl``,
  ``checkpoints/`` or result files) is refused with a `ValueError` that says how to resume
  (``--resume``, `resume=True`) or start over (``--overwrite``, `overwrite=True`).
- `overwrite=True` moves the earlier run's files (`RUN_LAYOUT`) into
  ``out/previous-<UTC time>/`` by renaming them; nothing is deleted.
- `resume=True` needs a checkpoint of the same fingerprint in ``out/checkpoints``; otherwise
  `ValueError` names the folder (or both fingerprints). A damaged latest checkpoint (truncated,
  empty, garbage) is renamed ``*.damaged-<UTC time>`` with a warning and the previous good one
  is used.
- The log is never truncated: a resumed run appends a segment marker
  (``{"run_segment": k, "start_iteration": N, "checkpoint": ...}``) and continues; the records
  of the interrupted segment after N stay in the file. `ambujax.io.recorder.RunLog.history` replays
  the log into the run's records as an uninterrupted run would have written them, and
  `Result.history` of a resumed run holds the same (the earlier records read back from the log).
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .. import _checks as C
from .. import _xla
from .. import io
from .. import params as P
from ..io import recorder
from ..design import (DEFAULT_SCENARIOS, Problem, Scenario, check_margin, design_space,
                      final_check, make_problem)
from ..design.scenarios import LEAD
from ..report import fmt
from ..simulation import STATUS_OK

# ----------------------------------------------------------------------------------------------
# The augmented-Lagrangian optimizer


class ALState(NamedTuple):
    """Everything the optimizer needs to continue (checkpointed as is)."""

    z: dict
    opt_state: object
    multipliers: jax.Array
    penalty: jax.Array
    step_scale: jax.Array
    best_violation: jax.Array
    iteration: jax.Array
    rejected: jax.Array


@dataclasses.dataclass(frozen=True)
class ALSettings:
    """Settings of the augmented-Lagrangian method."""

    method: str = "adam"
    """Inner minimizer of the augmented Lagrangian: ``"adam"`` or ``"lbfgs"`` (limited-memory
    BFGS with a zoom line search enforcing the strong Wolfe conditions; its memory restarts at
    every multiplier update, because the function changes there). Measured on the default
    problem with a 4-lag preview bank: L-BFGS reached objective 0.130 in 80 iterations and
    Adam 0.132 in 150, but an L-BFGS iteration cost about three Adam iterations (its line
    search evaluates several trial points), so neither wins on time; Adam, the better-tested,
    stays the default."""
    memory_size: int = 10
    """L-BFGS: number of curvature pairs kept."""
    learning_rate: float = 0.1
    """Adam: step size in the unconstrained coordinates (L-BFGS: unused, its line search picks
    the step)."""
    lr_decay: float = 0.997
    """Adam: per-iteration decay of the step size (Adam's steps have the size of the learning
    rate, so a decaying rate is what lets the iterates settle)."""
    warmup: int = 0
    """Adam: iterations over which the step size rises linearly from ``learning_rate / warmup``
    to ``learning_rate`` (0: none). Adam's first steps move every coordinate by about the
    learning rate whatever its gradient, which can throw a good starting design (a design file
    from an earlier run) far off before the moment estimates settle."""
    inner: int = 10
    """Iterations between multiplier updates."""
    penalty0: float = 10.0
    """Initial penalty μ."""
    penalty_growth: float = 4.0
    """Factor by which μ grows when the violation has not shrunk enough."""
    shrink: float = 0.5
    """Required shrink of the worst violation between multiplier updates."""
    tolerance: float = 1e-3
    """Violations (fractions of a limit) below this do not make the penalty grow."""
    max_penalty: float = 1e3
    """Largest penalty μ (≥ `penalty0`)."""
    patience: int | None = None
    """Convergence test: stop once `patience` iterations have passed since the best feasible
    objective last improved by more than `rel_tol` (relative); None runs `max_iter`
    iterations. A run without a feasible iterate never stops early."""
    rel_tol: float = 1e-3
    """Convergence test: the relative improvement of the best feasible objective that counts
    as progress."""
    step_scale: tuple = ()
    """Adam: ``((variable name, factor), ...)``: those variables' steps are `factor` times the
    learning rate (the others': 1). For variables that start far from where they matter, beside
    others that start at a good design — a preview gain from zero beside a tuned feedback."""

    def __post_init__(self):
        C.choice("ALSettings.method", self.method, METHODS)
        C.integer("ALSettings.memory_size", self.memory_size, low=1)
        C.integer("ALSettings.warmup", self.warmup, low=0,
                  fix="It is the number of iterations of the step size's linear warm-up "
                      "(0: none)")
        C.integer("ALSettings.inner", self.inner, low=1,
                  fix="It is the number of iterations between multiplier updates")
        if self.patience is not None:
            C.integer("ALSettings.patience", self.patience, low=1,
                      fix="It is the number of iterations without progress that ends a run "
                          "(None: run max_iter)")
        C.number("ALSettings.rel_tol", self.rel_tol, C.Range(0.0, 1.0, False, True))
        if not isinstance(self.step_scale, tuple) or not all(
                isinstance(x, tuple) and len(x) == 2 and isinstance(x[0], str)
                for x in self.step_scale):
            raise ValueError(f"ALSettings.step_scale = {self.step_scale!r} must be a tuple of "
                             "(variable name, factor) pairs.")
        for name, factor in self.step_scale:
            C.number(f"ALSettings.step_scale[{name!r}]", factor, C.POSITIVE,
                     fix="It multiplies the learning rate of that variable")
        for name, rule in (("learning_rate", C.POSITIVE), ("lr_decay", C.Range(0.0, 1.0, True)),
                           ("penalty0", C.POSITIVE), ("penalty_growth", C.Range(1.0)),
                           ("shrink", C.Range(0.0, 1.0, True)), ("tolerance", C.NONNEGATIVE),
                           ("max_penalty", C.Range(float(self.penalty0)
                                                   if C.is_finite(self.penalty0) else 0.0))):
            C.number(f"ALSettings.{name}", getattr(self, name), rule)


METHODS = ("adam", "lbfgs")
"""Inner minimizers of the augmented Lagrangian."""


def check_step_scale(space, settings: ALSettings) -> None:
    """`ValueError` unless every variable `settings.step_scale` names is one of the design
    space's variables and the method is Adam (the only one that uses it)."""
    if not settings.step_scale:
        return
    names = [v.name for v in space.variables]
    for name, _ in settings.step_scale:
        if name not in names:
            raise ValueError(f"step_scale names {name!r}, which is not a design variable; the "
                             f"design variables are {', '.join(names)}.")
    if settings.method != "adam":
        raise ValueError(f"step_scale scales Adam's steps; method = {settings.method!r} picks "
                         "its steps by a line search. Use method = 'adam' or drop step_scale.")


def _lagrangian(g, lam, mu):
    return jnp.sum(jnp.maximum(0.0, lam + mu * g) ** 2 - lam ** 2) / (2.0 * mu)


def _inner_optimizer(settings: ALSettings):
    if settings.method == "adam":
        return optax.scale_by_adam()
    if settings.method == "lbfgs":
        return optax.lbfgs(memory_size=settings.memory_size)
    raise ValueError(f"ALSettings.method = {settings.method!r}: use 'lbfgs' or 'adam'.")


def _init_state(problem: Problem, settings: ALSettings) -> ALState:
    z = problem.space.initial()
    opt = _inner_optimizer(settings)
    g_shape = jax.eval_shape(lambda zz: problem.evaluate(zz)[1], z).shape
    state = ALState(z=z, opt_state=opt.init(z), multipliers=jnp.zeros(g_shape),
                   penalty=jnp.asarray(settings.penalty0), step_scale=jnp.asarray(1.0),
                   best_violation=jnp.asarray(jnp.inf), iteration=jnp.asarray(0, jnp.int32),
                   rejected=jnp.asarray(0, jnp.int32))
    # Strongly typed leaves: `_advance` returns strongly typed arrays, and a weakly typed scalar
    # in the first state would make the second iteration compile the step again.
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype=jnp.result_type(x)), state)


def _lagr(problem, z, lam, mu):
    obj, g, aux = problem.evaluate(z)
    return obj + _lagrangian(g, lam, mu), (obj, g, aux)


@_xla.jit
def _evaluate_step(problem, state: ALState):
    """Augmented Lagrangian, objective, constraints, diagnostics and gradient at `state.z`;
    `finite` is False when anything is not finite or a scenario failed. Compiled once per
    problem structure (not once per `optimize` call), so resuming does not recompile more."""
    (lval, (obj, g, aux)), grad = jax.value_and_grad(_lagr, argnums=1, has_aux=True)(
        problem, state.z, state.multipliers, state.penalty)
    finite = (jnp.isfinite(lval) & jnp.all(jnp.isfinite(g))
              & jnp.all(jnp.array([jnp.all(jnp.isfinite(v))
                                   for v in jax.tree_util.tree_leaves(grad)]))
              & jnp.all(aux["status"] == STATUS_OK))
    return lval, obj, g, aux, grad, finite


@_xla.jit
def _advance(problem, state: ALState, lval, grad, g, settings: ALSettings):
    """One inner step (L-BFGS or Adam), and every `inner` iterations the multiplier and penalty
    update."""
    opt = _inner_optimizer(settings)
    if settings.method == "lbfgs":
        def value_fn(zz):
            return _lagr(problem, zz, state.multipliers, state.penalty)[0]

        updates, opt_state = opt.update(grad, state.opt_state, state.z, value=lval, grad=grad,
                                        value_fn=value_fn)
        z = jax.tree_util.tree_map(lambda zi, ui: zi + state.step_scale * ui, state.z, updates)
    else:
        updates, opt_state = opt.update(grad, state.opt_state)
        lr = settings.learning_rate * state.step_scale * settings.lr_decay ** state.iteration
        if settings.warmup:
            lr = lr * jnp.minimum(1.0, (state.iteration + 1.0) / settings.warmup)
        scale = dict(settings.step_scale)
        z = {k: jax.tree_util.tree_map(lambda zi, ui, f=scale.get(k, 1.0): zi - lr * f * ui,
                                       state.z[k], updates[k]) for k in state.z}
    it = state.iteration + 1
    update = (it % settings.inner) == 0
    if settings.method == "lbfgs":
        # The augmented Lagrangian changes with the multipliers: start a fresh memory.
        fresh = opt.init(z)
        opt_state = jax.tree_util.tree_map(lambda a, b: jnp.where(update, a, b), fresh,
                                           opt_state)
    violation = jnp.max(jnp.maximum(g, 0.0))
    lam = jnp.where(update, jnp.maximum(0.0, state.multipliers + state.penalty * g),
                    state.multipliers)
    grow = update & (violation > jnp.maximum(settings.shrink * state.best_violation,
                                             settings.tolerance))
    mu = jnp.where(grow, jnp.minimum(state.penalty * settings.penalty_growth,
                                     settings.max_penalty), state.penalty)
    best = jnp.where(update, jnp.minimum(violation, state.best_violation), state.best_violation)
    return state._replace(z=z, opt_state=opt_state, multipliers=lam, penalty=mu,
                          best_violation=best, iteration=it)


class _Progress:
    """The convergence test's memory: the iteration and objective of the best feasible
    iterate's last improvement by more than `rel_tol`. Rebuilt from the records alone (a
    resumed run replays the records before its checkpoint), so a resumed run stops where an
    uninterrupted one does."""

    def __init__(self, rel_tol: float):
        self.rel_tol, self.ref_obj, self.ref_it = rel_tol, np.inf, None

    def see(self, record: dict) -> None:
        if record.get("accepted") and record.get("feasible") and \
                record["objective"] < self.ref_obj * (1.0 - self.rel_tol):
            self.ref_obj, self.ref_it = record["objective"], record["iteration"]

    def stalled(self, iteration: int, patience: int | None) -> bool:
        """Whether `patience` iterations have passed, up to `iteration`, without progress."""
        return (patience is not None and self.ref_it is not None
                and iteration - self.ref_it >= patience)


def run_fingerprint(settings: ALSettings | None = None, config_meta: dict | None = None) -> str:
    """The fingerprint (`ambujax.io.recorder.config_hash`) that `optimize` records in the run
    manifest and in every checkpoint: of `config_meta` and the `ALSettings` (not of `max_iter`
    or `checkpoint_every`, which a resumed run may change).

    **Arguments:** `settings` and `config_meta` as in `optimize`.

    **Returns:** 64 hex digits.
    """
    settings = ALSettings() if settings is None else settings
    return recorder.config_hash({"config": config_meta or {},
                                 "settings": dataclasses.asdict(settings)})


RUN_LAYOUT = recorder.RunLayout(
    kind="optimization", manifest="run.json",
    entries=("run.json", "log.jsonl", "checkpoints", "starts.json", "design.toml",
             "design.json", "convergence.png", "optimized_design.md"),
    log="log.jsonl",
    resume_hint="rerun with --resume (Python: resume=True)")
"""What an optimization run writes into its folder (`ambujax.io.recorder.RunLayout`): these entries
are what makes a folder "hold a run" and what `overwrite=True` moves aside."""


def check_out_folder(out, settings: ALSettings | None = None, config_meta: dict | None = None,
                     *, resume=False, overwrite=False) -> str:
    """Check, without changing anything, that `optimize(..., out=out, resume=resume,
    overwrite=overwrite)` may use the folder (the rules of the module docstring), so that a
    command can refuse before it builds and compiles the problem.

    **Returns:** `"fresh"`, `"overwrite"` or `"resume"`; raises `ValueError` as `optimize` would,
    a resume without a checkpoint to resume from included.
    """
    mode = recorder.check_run_folder(Path(out), RUN_LAYOUT,
                                     run_fingerprint(settings, config_meta), resume=resume,
                                     overwrite=overwrite)
    if mode == "resume" and not any((Path(out) / "checkpoints").glob("ckpt_*.npz")):
        raise ValueError(_NO_CHECKPOINT.format(folder=Path(out) / "checkpoints"))
    return mode


_NO_CHECKPOINT = ("nothing to resume from: {folder} holds no checkpoint (ckpt_*.npz), although "
                  "the folder holds a run (it was stopped before its first checkpoint, or its "
                  "checkpoints were removed). Start over with --overwrite (Python: "
                  "overwrite=True), which moves that run aside.")


def _design_g(aux):
    """The true constraints less the problem's required margin (`Problem.margin`): ≤ 0 where a
    design is feasible. (A problem without a margin gives only ``g_true``.)"""
    return aux["g_design"] if "g_design" in aux else aux["g_true"]


def screen_starts(problem: Problem, starts, settings: ALSettings | None = None,
                  names=None, status: Callable | None = None) -> tuple[int, list]:
    """Evaluate each starting design of `starts` (unconstrained vectors, as
    `DesignSpace.initial`) and choose one (module docstring, "Starts").

    **Arguments:** `problem`, the `starts`, the `settings` of the run (the evaluation is the
    iterations' own, compiled once), optional `names` of the starts for the table, and
    `status`, called with a line of text before the screening and after each start.

    **Returns:** ``(index, rows)``: the chosen start and one row per start (name, objective,
    worst true constraint ``max g`` — negative inside every limit, the worst margin's
    opposite —, whether it is feasible (every limit with the required margin), whether
    it simulated to finite values in every scenario, and the evaluation's wall time in s, the
    first including the compilation). Raises `FloatingPointError`
    when no start simulates to finite values.
    """
    settings = ALSettings() if settings is None else settings
    starts = list(starts)
    if not starts:
        raise ValueError("screen_starts needs at least one starting design.")
    names = [f"start {k}" for k in range(len(starts))] if names is None else list(names)
    state = _init_state(problem, settings)
    rows = []
    say = status or (lambda message: None)
    say(f"screening {len(starts)} start(s); the first evaluation compiles the objective's "
        "gradient (first call)...")
    for name, z in zip(names, starts):
        z = jax.tree_util.tree_map(lambda a, b: jnp.asarray(b, dtype=a.dtype), state.z, z)
        t0 = time.perf_counter()
        _, obj, _, aux, _, finite = jax.block_until_ready(
            _evaluate_step(problem, state._replace(z=z)))
        worst = -float(jnp.max(aux["g_true"]))  # the smallest margin 1 − value / limit
        rows.append({"name": name, "objective": float(obj), "worst_margin": worst,
                     "feasible": bool(finite) and bool(jnp.all(_design_g(aux) <= 0.0)),
                     "finite": bool(finite),
                     "seconds": time.perf_counter() - t0})
        r = rows[-1]
        say(f"  start {len(rows)}/{len(starts)} {name}: objective {r['objective']:.4g}, worst "
            f"margin {fmt.margin_pct(worst)} ({r['seconds']:.4g} s"
            + (", compiling included)" if len(rows) == 1 else ")"))
    feasible = [k for k, r in enumerate(rows) if r["feasible"]]
    finite = [k for k, r in enumerate(rows) if r["finite"]]
    if feasible:
        best = min(feasible, key=lambda k: rows[k]["objective"])
    elif finite:
        best = max(finite, key=lambda k: rows[k]["worst_margin"])
    else:
        raise FloatingPointError(
            f"none of the {len(rows)} starting designs ({', '.join(names)}) simulates to "
            "finite, stable values in every scenario; change the starts or the scenarios.")
    for k, r in enumerate(rows):
        r["chosen"] = k == best
    return best, rows


def _current(record: dict) -> dict:
    """A log or screening record as this version writes it: records of runs logged before the
    margin convention (``worst_constraint``, the largest value / limit − 1) gain
    ``worst_margin`` (its negative, the smallest 1 − value / limit)."""
    if "worst_constraint" in record and "worst_margin" not in record:
        record = {**record, "worst_margin": -record["worst_constraint"]}
    return record


class Result(NamedTuple):
    state: ALState
    history: list
    final: dict
    wall_time_s: float
    compile_time_s: float


def optimize(problem: Problem, *, max_iter=60, settings: ALSettings | None = None,
             out: Path | str | None = None, resume=False, overwrite=False, checkpoint_every=10,
             progress: Callable | None = None, config_meta: dict | None = None,
             starts=None, start_names=None, status: Callable | None = None) -> Result:
    """Run the augmented-Lagrangian design optimization (see the module docstring).

    **Arguments:**

    - `problem`: a `Problem` (`make_problem`).
    - `max_iter`: total number of iterations (accepted or rejected trial steps).
    - `settings`: `ALSettings`.
    - `out`: folder of the run: manifest (``run.json``), log (``log.jsonl``) and checkpoints
      (``checkpoints/``); None keeps nothing on disk (and cannot resume). A folder that already
      holds a run is refused unless `resume` or `overwrite` says what to do with it (see
      "Recorder and resume" in the module docstring).
    - `resume`: continue from the last good checkpoint in `out` (a `ValueError` if there is
      none, or if it belongs to another configuration).
    - `overwrite`: start a new run even though `out` holds one, after moving the earlier run's
      files into ``out/previous-<UTC time>/`` (renamed, never deleted).
    - `checkpoint_every`: iterations between checkpoints (one is also written at the start and
      at the end).
    - `progress`: called with each iteration's log record (a dict: iteration, accepted,
      objective, worst_margin — the smallest margin 1 − value / limit, a fraction —, ...).
    - `status`: called with a line of text before and after each phase that can take long
      (the screening of the starts, the gradient's first compilation, the final check).
    - `config_meta`: JSON-serializable description of the run; a checkpoint written with a
      different one is refused on resume.
    - `starts`, `start_names`: starting designs (unconstrained vectors) to screen before the
      first iteration, and their names (`screen_starts`; module docstring, "Starts"); None
      starts from the design space's initial design. Not used on resume (the checkpoint holds
      the run's state).

    **Returns:** a `Result` with the final state, the per-iteration history (on resume, the
    records before the checkpoint come back from the log, so the history is the whole run's),
    the final evaluation (true constraints by re-simulation) and timings. Raises `ValueError`
    for the folder rules above, and when another process runs in `out` (its `RunLock`, held
    for the whole run).
    """
    lock = contextlib.nullcontext()
    if out is not None:
        # The folder rules first (no side effects), so a refused run leaves no trace; then
        # the lock.
        check_out_folder(out, ALSettings() if settings is None else settings, config_meta,
                         resume=resume, overwrite=overwrite)
        lock = recorder.run_lock(out)
    with lock:
        return _optimize(problem, max_iter, settings, out, resume, overwrite, checkpoint_every,
                         progress, config_meta, starts, start_names, status)


def _optimize(problem, max_iter, settings, out, resume, overwrite, checkpoint_every, progress,
              config_meta, starts, start_names, status) -> Result:
    """`optimize`, its run folder (if any) locked by the caller."""
    settings = ALSettings() if settings is None else settings
    check_step_scale(problem.space, settings)
    say = status or (lambda message: None)
    t_start = time.perf_counter()
    state = _init_state(problem, settings)
    # `prev` is the last accepted iterate (to go back to when a trial step fails); it is part of
    # what is checkpointed, so that a resumed run takes exactly the same decisions.
    # The answer is the best iterate that met every true constraint (objective, z); tracked in
    # the checkpoint too.
    carry = (state, state, jnp.asarray(False), state.z, jnp.asarray(jnp.inf))
    log = ckpt = chash = None
    screened = None
    history = []
    if out is None and resume:
        raise ValueError("resume=True needs out= (the folder of the run to continue).")
    if out is not None:
        out = Path(out)
        chash = run_fingerprint(settings, config_meta)
        mode, manifest = recorder.open_run_folder(out, RUN_LAYOUT, chash, resume=resume,
                                                  overwrite=overwrite)
        ckpt = recorder.Checkpointer(out / "checkpoints", every=checkpoint_every)
        log_path = out / "log.jsonl"
        from_ckpt = None
        if mode == "resume":
            restored = ckpt.restore_good(carry, expect_meta={"config_hash": chash})
            if restored is None:
                raise ValueError(_NO_CHECKPOINT.format(folder=out / "checkpoints"))
            carry, _, path = restored
            from_ckpt = str(path.relative_to(out))
            if manifest is None:  # a folder from before run manifests: record whose it is
                recorder.write_manifest(out, RUN_LAYOUT, chash)
        if mode == "resume" and (out / "starts.json").is_file():
            screened = [_current(r) for r in json.loads((out / "starts.json").read_text())]
        log = recorder.RunLog(log_path)
        # Records are numbered by the iteration they evaluated; a checkpoint at iteration N
        # holds the state about to evaluate N. Nothing is removed from the log: the records of
        # an interrupted segment after N stay, and the segment marker tells readers (and
        # RunLog.history) which records make up the run.
        start = int(carry[0].iteration)
        if from_ckpt is not None:
            history = [_current(r) for r in recorder.RunLog.history(log_path)
                       if r["iteration"] < start]
        if from_ckpt is None and starts is not None:
            carry, screened = _screened_carry(problem, settings, starts, start_names, status)
            io.write_json(out / "starts.json", screened)
        log.append(log.segment_record(start, checkpoint=from_ckpt, config_hash=chash))
        if from_ckpt is None:  # a checkpoint of the start: a run killed early can resume too
            ckpt.maybe_save(start, carry, {"config_hash": chash}, force=True)
    elif starts is not None:
        carry, screened = _screened_carry(problem, settings, starts, start_names, status)

    # With starts screened, the first screening evaluation compiled the step.
    compile_time = screened[0]["seconds"] if screened and not resume else None
    state, prev, has_prev, best_z, best_obj = carry
    tracker = _Progress(settings.rel_tol)
    for record in history:
        tracker.see(record)
    stop = "max_iter"
    while int(state.iteration) < max_iter:
        if tracker.stalled(int(state.iteration), settings.patience):
            stop = "converged"
            break
        t0 = time.perf_counter()
        if compile_time is None:
            say("compiling the objective's gradient (first call)...")
        lval, obj, g, aux, grad, finite = _evaluate_step(problem, state)
        if compile_time is None:
            jax.block_until_ready(lval)
            compile_time = time.perf_counter() - t0
            say(f"  compiled and evaluated in {compile_time:.4g} s")
        it = int(state.iteration)
        if not bool(finite):
            if not bool(has_prev):
                raise FloatingPointError(
                    "the initial design does not simulate to finite, stable values in every "
                    "scenario; change the initial design or the scenarios.")
            # Reject the trial: back to the last accepted iterate, half the step.
            state = prev._replace(step_scale=state.step_scale * 0.5,
                                  iteration=state.iteration + 1, rejected=state.rejected + 1)
            record = {"iteration": it, "accepted": False, "step_scale": float(state.step_scale)}
        else:
            prev, has_prev = state, jnp.asarray(True)
            feasible = bool(jnp.all(_design_g(aux) <= 0.0))
            if feasible and float(obj) < float(best_obj):
                best_z, best_obj = state.z, jnp.asarray(obj)
            record = {
                "iteration": it, "accepted": True,
                "objective": float(obj), "lagrangian": float(lval),
                "worst_margin": -float(jnp.max(aux["g_true"])), "feasible": feasible,
                "constraints": np.asarray(g), "multipliers": np.asarray(state.multipliers),
                "penalty": float(state.penalty), "step_scale": float(state.step_scale),
                "reduction_a_w_pct": np.asarray(aux.get("reduction_a_w_pct", np.nan)),
                "design": problem.space.describe(state.z),
            }
            state = _advance(problem, state, lval, grad, g, settings)
        history.append(record)
        tracker.see(record)
        if log is not None:
            log.append(record)
        if progress is not None:
            progress(record)
        if ckpt is not None:
            ckpt.maybe_save(int(state.iteration), (state, prev, has_prev, best_z, best_obj),
                            {"config_hash": chash})
    if ckpt is not None:
        ckpt.maybe_save(int(state.iteration), (state, prev, has_prev, best_z, best_obj),
                        {"config_hash": chash}, force=True)
    # The answer: the best feasible iterate; if none was feasible, the last accepted one.
    answer = best_z if np.isfinite(float(best_obj)) else (prev.z if bool(has_prev) else state.z)
    say("final check: the answer re-simulated in every scenario...")
    t0 = time.perf_counter()
    final = final_check(problem, answer)
    say(f"  done in {time.perf_counter() - t0:.4g} s")
    final["feasible_iterate_found"] = bool(np.isfinite(float(best_obj)))
    final["stop"] = stop
    if screened is not None:
        final["starts"] = screened
    return Result(state=state._replace(z=answer), history=history, final=final,
                  wall_time_s=time.perf_counter() - t_start,
                  compile_time_s=float(compile_time or 0.0))


def _screened_carry(problem, settings, starts, names, status=None):
    """The optimizer's first carry from the start `screen_starts` chooses, and the screening's
    rows."""
    best, rows = screen_starts(problem, starts, settings, names, status)
    state = _init_state(problem, settings)
    z = jax.tree_util.tree_map(lambda a, b: jnp.asarray(b, dtype=a.dtype), state.z,
                               list(starts)[best])
    state = state._replace(z=z, opt_state=_inner_optimizer(settings).init(z))
    return (state, state, jnp.asarray(False), state.z, jnp.asarray(jnp.inf)), rows


# ----------------------------------------------------------------------------------------------
# Configuration files and results

_CONFIG_KEYS = {"optimize", "scenario", "variables", "uncertainty"}
_OPTIMIZE_KEYS = {"controller", "max_iter", "duration", "dt", "method", "memory_size", "learning_rate",
                  "lr_decay", "warmup", "inner", "penalty0", "penalty_growth", "shrink", "tolerance",
                  "max_penalty", "checkpoint_every", "remat", "preview_lags", "objective",
                  "patience", "rel_tol", "start", "margin", "step_scale"}
_SCENARIO_KEYS = {"road", "speed_kmh", "load", "weight", "lead_m"}
_VARIABLE_KEYS = {"lower", "upper", "initial", "scale", "unit"}


def load_config(path) -> dict:
    """Read a design TOML file (see ``studies/design.toml``) and check every key.

    Sections: ``[optimize]`` (controller — the registry name of the controller to design,
    ``"mrac"`` by default, see `ambujax.controllers.names` — max_iter, duration, dt, method, memory_size, learning_rate,
    lr_decay, warmup, inner, penalty0, penalty_growth, shrink, tolerance, max_penalty, checkpoint_every,
    remat, preview_lags — lags per input of the MRAC's front-to-rear preview bank, 0 by
    default —, objective, patience, rel_tol, margin — the fraction of every limit a design must
    keep free, 0 by default —, start — a design file or a list of them, relative
    to this file's folder, whose designs are screened with the initial design before the first
    iteration, see `screen_starts`), ``[[scenario]]`` (road, speed_kmh, load, weight, lead_m) and ``[variables."<name>"]``
    (lower, upper, initial, scale, unit) to change the bounds of a default variable, or to
    promote any tunable of the controller (``"NAME.FIELD"``: missing keys take the tunable's
    declared bounds and default) or any physical parameter (by its path: lower, upper and
    initial needed) to a design variable. Unknown keys raise `ValueError` naming them.
    """
    from .. import io

    path, cfg = io.read_toml(path)

    def check(section, got, allowed):
        io.check_keys(path, section, got, allowed)

    check("the file", cfg, _CONFIG_KEYS)
    check("[optimize]", cfg.get("optimize", {}), _OPTIMIZE_KEYS)
    for i, sc in enumerate(cfg.get("scenario", [])):
        check(f"[[scenario]] #{i + 1}", sc, _SCENARIO_KEYS)
        if "road" not in sc or "speed_kmh" not in sc:
            raise ValueError(f"{path}: [[scenario]] #{i + 1} needs road and speed_kmh.")
    for name, spec in cfg.get("variables", {}).items():
        if not isinstance(spec, dict):
            raise ValueError(f"{path}: [variables] {name} must be a table of "
                             f"{', '.join(sorted(_VARIABLE_KEYS))}.")
        check(f"[variables.\"{name}\"]", spec, _VARIABLE_KEYS)
    opt = cfg.get("optimize", {})
    if "start" in opt:
        starts = opt["start"] if isinstance(opt["start"], list) else [opt["start"]]
        if not starts or not all(isinstance(x, str) for x in starts):
            raise ValueError(f"{path}: [optimize] start = {opt['start']!r} must be a design file "
                             "or a list of design files (design.toml or design.json written by "
                             "'ambujax optimize'), relative to this file's folder.")
        resolved = [str((path.parent / x).resolve()) for x in starts]
        for given, full in zip(starts, resolved):
            if not Path(full).is_file():
                raise ValueError(f"{path}: [optimize] start {given!r}: no such file ({full}).")
        cfg["optimize"] = {**opt, "start": resolved}
    return cfg


def max_iter_of(cfg: dict) -> int:
    """The iteration budget of a loaded config (``[optimize] max_iter``, 60 by default)."""
    return C.integer("[optimize] max_iter", cfg.get("optimize", {}).get("max_iter", 60), low=0)


def settings_from_config(cfg: dict) -> ALSettings:
    """The `ALSettings` of a loaded config's ``[optimize]`` table (no compute; an unknown method
    raises `ValueError`)."""
    opt = dict(cfg.get("optimize", {}))
    floats = ("learning_rate", "lr_decay", "penalty0", "penalty_growth", "shrink", "tolerance",
              "max_penalty")
    kw = {k: C.number(f"[optimize] {k}", opt[k]) for k in floats if k in opt}
    kw.update({k: C.integer(f"[optimize] {k}", opt[k], low=1)
               for k in ("memory_size", "inner", "patience") if k in opt})
    if "warmup" in opt:
        kw["warmup"] = C.integer("[optimize] warmup", opt["warmup"], low=0)
    if "rel_tol" in opt:
        kw["rel_tol"] = C.number("[optimize] rel_tol", opt["rel_tol"])
    if "method" in opt:
        kw["method"] = C.choice("[optimize] method", opt["method"], METHODS)
    if "step_scale" in opt:
        table = opt["step_scale"]
        if not isinstance(table, dict):
            raise ValueError(f"[optimize] step_scale = {table!r} must be a table of design "
                             'variable names and factors, e.g. {"sof_preview.preview_gain" = 20}.')
        kw["step_scale"] = tuple(
            (str(k), C.number(f"[optimize] step_scale {k!r}", v, C.POSITIVE))
            for k, v in sorted(table.items()))
    try:
        return ALSettings(**kw)
    except ValueError as e:
        raise ValueError(str(e).replace("ALSettings.", "[optimize] ")) from None


def problem_from_config(cfg: dict, status: Callable | None = None
                        ) -> tuple[Problem, ALSettings, dict]:
    """Build the `Problem`, the `ALSettings` and the run options from a loaded config (`status`:
    called with a line of text before and after the reference rides are simulated; by default
    `optimize_config`'s).

    Every setting is checked first — its type (a number where a number belongs, a whole number
    for counts, a string for names), its range, and the design variables' bounds against the
    physics (`DesignSpace.check`) — so that a mistake in the file is reported, naming the key,
    before the non-isolated reference rides are simulated."""
    from .. import controllers
    from ..design import DEFAULT_CONTROLLER, Variable, controller_variable, default_variables
    from ..design import objective_weights, resolve

    opt = dict(cfg.get("optimize", {}))
    base = P.Params()
    settings = settings_from_config(cfg)
    controller = C.choice("[optimize] controller", opt.get("controller", DEFAULT_CONTROLLER),
                          controllers.names())
    options = {}
    if "preview_lags" in opt:
        options["preview_lags"] = C.integer("[optimize] preview_lags", opt["preview_lags"], 0, 16)
    duration = C.number("[optimize] duration", opt.get("duration", 8.0), C.POSITIVE, "s")
    dt = C.number("[optimize] dt", opt.get("dt", 1e-3), C.POSITIVE, "s")
    remat = opt.get("remat", False)
    if not isinstance(remat, bool):
        raise ValueError(f"[optimize] remat = {remat!r} must be true or false.")
    run = {"max_iter": max_iter_of(cfg),
           "checkpoint_every": C.integer("[optimize] checkpoint_every",
                                         opt.get("checkpoint_every", 10), low=1),
           "controller": controller}
    try:
        variables = {v.name: v for v in default_variables(base, controller, **options)}
    except ValueError as e:
        raise ValueError(f"[optimize]: {e}") from None
    spec_c = controllers.get(controller)
    for name, spec in cfg.get("variables", {}).items():
        where = f'[variables."{name}"]'
        for key in ("lower", "upper", "initial"):
            if key in spec:
                _check_numbers(f"{where} {key}", spec[key])
        for key in ("scale", "unit"):
            if key in spec and not isinstance(spec[key], str):
                raise ValueError(f"{where} {key} = {spec[key]!r} must be a string.")
        try:
            kind, target = resolve(name, controller)
            old = variables.get(name)
            if old is None and kind == "controller":  # a tunable outside the default space
                old = controller_variable(controller, spec_c.tunable(target))
            if old is None:
                missing = {"lower", "upper", "initial"} - set(spec)
                if missing:
                    raise ValueError(f"new design variable {name!r} needs "
                                     f"{', '.join(sorted(missing))}.")
                variables[name] = Variable(name, spec["lower"], spec["upper"], spec["initial"],
                                           spec.get("scale", "linear"),
                                           spec.get("unit", P.field_info(name)["unit"]))
            else:
                variables[name] = Variable(name, spec.get("lower", old.lower),
                                           spec.get("upper", old.upper),
                                           spec.get("initial", old.initial),
                                           spec.get("scale", old.scale),
                                           spec.get("unit", old.unit))
        except ValueError as e:
            raise ValueError(f"{where}: {e}") from None
    space = design_space(tuple(variables.values()), base, controller)
    try:
        check_step_scale(space, settings)
    except ValueError as e:
        raise ValueError(f"[optimize] {e}") from None
    scenarios = []
    for i, sc in enumerate(cfg.get("scenario", [])):
        where = f"[[scenario]] #{i + 1}"
        if not isinstance(sc["road"], str):
            raise ValueError(f"{where} road = {sc['road']!r} must be a string (step, watt or "
                             "iso8608:CLASS[:SEED]).")
        scenarios.append(Scenario(
            sc["road"], C.number(f"{where} speed_kmh", sc["speed_kmh"], C.POSITIVE, "km/h"),
            C.choice(f"{where} load", sc.get("load", "nominal"), P.LOAD_CASES),
            C.number(f"{where} weight", sc.get("weight", 1.0), C.NONNEGATIVE),
            C.number(f"{where} lead_m", sc.get("lead_m", LEAD), C.NONNEGATIVE, "m")))
    scenarios = tuple(scenarios) or DEFAULT_SCENARIOS
    run["scenarios"] = [dataclasses.asdict(s) for s in scenarios]
    try:
        objective = objective_weights(opt.get("objective", "comfort"))
    except ValueError as e:
        raise ValueError(f"[optimize] {e}") from None
    run["objective"] = dict(objective)
    run["starts"] = start_designs(space, opt.get("start", []))
    margin = check_margin("[optimize] margin", opt.get("margin", 0.0))
    uncertainty = uncertainty_of(cfg)
    run["uncertainty"] = None if uncertainty is None else dataclasses.asdict(uncertainty)
    say = status or _STATUS.get() or (lambda message: None)
    say(f"building the problem: the non-isolated reference rides of {len(scenarios)} "
        "scenario(s) (compiled on the first call)...")
    t0 = time.perf_counter()
    problem = make_problem(space, scenarios, duration=duration, dt=dt, remat=remat,
                           objective=dict(objective), margin=margin, uncertainty=uncertainty)
    say(f"  done in {time.perf_counter() - t0:.4g} s")
    run["names"] = list(problem.names)
    return problem, settings, run


_STATUS = contextvars.ContextVar("ambujax_optimize_status", default=None)
"""The `status` callback of the `optimize_config` call in progress, for `problem_from_config`."""


def uncertainty_of(cfg: dict):
    """The `ambujax.design.UncertaintySet` of a loaded config's ``[uncertainty]`` table (see
    ``studies/uncertainty.toml``), or None without one. Unknown keys and bad values raise
    `ValueError` naming them."""
    from ..design.uncertainty import UncertaintySet

    table = cfg.get("uncertainty")
    if table is None:
        return None
    known = {f.name for f in dataclasses.fields(UncertaintySet)}
    unknown = sorted(set(table) - known)
    if unknown:
        raise ValueError(f"[uncertainty]: unknown key(s) {', '.join(unknown)}; the keys are "
                         f"{', '.join(sorted(known))}.")
    kw = {k: tuple(v) if isinstance(v, list) else v for k, v in table.items()}
    try:
        return UncertaintySet(**kw)
    except ValueError as e:
        raise ValueError(f"[uncertainty] {e}") from None


def optimize_config(cfg: dict, *, max_iter: int | None = None, out=None, resume=False,
                    overwrite=False, progress: Callable | None = None,
                    status: Callable | None = None):
    """Build the problem of a loaded design file (`load_config`, or ``{}`` for the built-in
    defaults) and optimize it from its starts (`start_designs`), as ``ambujax optimize`` does.

    **Returns:** ``(problem, result, run)``: the `Problem`, the `Result` and the run options of
    `problem_from_config` (scenarios, max_iter, ...). `max_iter` overrides the file's; `out`,
    `resume`, `overwrite`, `progress` and `status` are `optimize`'s (`status` also hears of the
    problem's construction, which simulates the reference rides).
    """
    token = _STATUS.set(status)  # problem_from_config's status (its signature kept as it was)
    try:
        problem, settings, run = problem_from_config(cfg)
    finally:
        _STATUS.reset(token)
    starts = run["starts"]
    result = optimize(problem, max_iter=run["max_iter"] if max_iter is None else max_iter,
                      settings=settings, out=out, resume=resume, overwrite=overwrite,
                      checkpoint_every=run["checkpoint_every"], progress=progress,
                      config_meta={"config": cfg},
                      starts=None if starts is None else [z for _, z in starts],
                      start_names=None if starts is None else [n for n, _ in starts],
                      status=status)
    return problem, result, run


def _shown(path) -> str:
    """A start file's name for tables: relative to the working folder where it lies inside it,
    else the path as given."""
    rel = os.path.relpath(path)
    return str(path) if rel.startswith("..") else rel


def start_designs(space, paths) -> list | None:
    """The starts to screen (`screen_starts`) for the design files `paths`: the space's initial
    design first, then each file's design (`ambujax.design.start_values`), as ``(name, z)``
    pairs (a file's name relative to the working folder where it lies inside it); None without files. A file's value outside the space's bounds raises `ValueError`
    naming the file and the variable."""
    from ..design import design_point

    if not paths:
        return None
    out = [("initial design", space.initial())]
    for path in paths:
        try:
            out.append((_shown(path), design_point(path, space)))
        except ValueError as e:
            raise ValueError(f"[optimize] start {path}: {e}") from None
    return out


def _check_numbers(name, value):
    """A number or a (nested) list of numbers, all finite; else `ValueError` naming `name`."""
    if isinstance(value, list):
        for i, v in enumerate(value):
            _check_numbers(f"{name}[{i}]", v)
    else:
        C.number(name, value)
