"""Recording and checkpointing long design runs, so they can be interrupted and resumed.

Two pieces of state leave a design run: a log of what each iteration did ([`RunLog`][]) and the
full state needed to continue ([`save_checkpoint`][] / [`load_checkpoint`][], rotated by
[`Checkpointer`][]). [`config_hash`][] fingerprints the configuration, so that a resumed run can
refuse a checkpoint that another configuration wrote. The rules for the folder a run lives in
([`open_run_folder`][]: which folders a new run may use, resume, overwrite) are defined here
once, for `ambujax.analysis.optimize` and `ambujax.analysis.sweep`.

**Guarantees.**

- *Runs are never lost.* A folder holds one run, named by its manifest (a small JSON file with
  the run's [`config_hash`][], written atomically before anything else). A new run into a folder
  that holds a run (its manifest, a non-empty log, checkpoints or result files: see
  [`run_evidence`][]) is refused with a `ValueError` that says how to resume (`--resume`) or to
  start over with `--overwrite` (Python: `overwrite=True`). `--overwrite` moves the earlier run's
  files into `FOLDER/previous-<UTC time>/` by renaming them ([`move_aside`][]); nothing is
  deleted and every file keeps its bytes. `--resume` with nothing to resume from, or into the
  run of another configuration, is a `ValueError` naming the folder (and both fingerprints'
  short forms).
- *The log is never truncated.* Records are only ever appended. A resumed run appends a segment
  marker (`{"run_segment": k, "start_iteration": N, ...}`) and goes on; the records an
  interrupted segment wrote after its last checkpoint stay in the file, and
  [`RunLog.history`][] replays the markers to give the records of the run as an uninterrupted
  run would have written them.
- *Damaged checkpoints are set aside, not fatal.* A checkpoint that can't be read (empty,
  truncated, random bytes, a failed CRC, missing entries: [`CheckpointDamaged`][]) is renamed
  `NAME.damaged-<UTC time>` with a [`RunFolderWarning`][] naming it, and
  [`Checkpointer.restore`][] falls back to the previous good one; if none is good, a plain
  `ValueError` says so. [`Checkpointer`][] only deletes the current run's own older checkpoints
  (rotation, `keep`), never newer ones.

- *Atomic.* Checkpoints and rewritten logs go through `ambujax.io.atomic_write_bytes`: the bytes
  are written to a temporary file in the destination folder, flushed and fsynced, and then renamed
  over the destination with `os.replace`; the folder is fsynced afterwards where the platform
  allows it. A crash at any moment leaves either the old file or the new one, never a mixture,
  and the temporary file is removed if the write fails. Log records are appended one line at a
  time, each flushed and fsynced; a line torn by a crash is ignored when the log is read and cut
  off when it is opened again for appending.
- *Open formats.* A checkpoint is a plain NumPy `.npz` archive (a zip of `.npy` files) that any
  NumPy can read: one array per PyTree leaf, named `leaf_00000`, `leaf_00001`, ... in
  `jax.tree_util.tree_flatten` order, and three JSON / text entries, `__manifest__` (format
  version, each leaf's key path, dtype and shape), `__meta__` (the caller's metadata) and
  `__treedef__` (`str(treedef)`, for checking). The log is JSON lines (one JSON object per line,
  non-finite floats written as `null`).
- *No pickle.* Only numeric, boolean and PRNG-key leaves are accepted when saving, and loading
  always uses `np.load(path, allow_pickle=False)`, so a file that contains an object array is
  rejected with `ValueError` instead of running code.
- *Bitwise resume.* Every leaf is stored with its exact dtype and bits (float64 stays float64,
  int32 stays int32, `uint32` PRNG keys too; NaN payloads and signed zeros survive). Typed PRNG
  keys (`jax.random.key`) are stored as their `uint32` key data plus the implementation name, and
  JAX's extended float types (e.g. `bfloat16`) as unsigned integers of the same width plus the
  dtype name. JAX's weak typing of 0-d leaves (Python scalars, `jnp.asarray(1.0)`), which decides
  dtype promotion, is restored too. An optimization continued from a checkpoint therefore computes
  exactly what the uninterrupted run would have computed (given the same code, JAX version and
  device).
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import io
import json
import os
import re
import warnings
import zipfile
import zlib
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .files import atomic_write_bytes, to_jsonable

__all__ = [
    "RunLock",
    "run_lock",
    "RunLog",
    "save_checkpoint",
    "load_checkpoint",
    "Checkpointer",
    "CheckpointDamaged",
    "RunFolderWarning",
    "RunLayout",
    "run_evidence",
    "check_run_folder",
    "open_run_folder",
    "move_aside",
    "set_aside_damaged",
    "write_manifest",
    "config_hash",
    "short_hash",
]

_FORMAT = "ambujax-checkpoint"
_VERSION = 1
_MANIFEST = "__manifest__"
_META = "__meta__"
_TREEDEF = "__treedef__"
_RESUME_HINT = (
    "The checkpoint was written by a different configuration or code version: resume with the "
    "configuration (and ambujax version) that wrote it, or start over by running without "
    "--resume and with --overwrite (Python: overwrite=True), which moves the earlier run aside "
    "(nothing is deleted)."
)
_CKPT_RE = re.compile(r"^ckpt_(\d{6,})\.npz$")


def _fsync_dir(folder) -> None:
    """Make a rename or creation in `folder` durable (a no-op where directories can't be opened)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _dumps(obj) -> str:
    """Strict JSON (no NaN / Infinity tokens) of `obj` after `ambujax.io.to_jsonable`."""
    return json.dumps(to_jsonable(obj), allow_nan=False)


# ------------------------------------------------------------------------------------------------
# Run log
# ------------------------------------------------------------------------------------------------


def _complete_lines(path) -> list[str]:
    """The newline-terminated lines of `path` (a torn, unterminated last line is dropped)."""
    data = Path(path).read_bytes()
    if not data:
        return []
    pieces = data.split(b"\n")
    # After splitting, the last piece is b"" when the file ends with a newline; otherwise it is a
    # record that a crash cut short. Either way it is not a complete line.
    return [p.decode("utf-8") for p in pieces[:-1]]


def _parse_lines(path, lines) -> list[tuple[str, dict]]:
    out = []
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as e:
            raise ValueError(
                f"{path}: line {number} is not valid JSON ({e.msg}); only a torn last line is "
                "expected after a crash, so the log is damaged."
            ) from None
        if not isinstance(record, dict):
            raise ValueError(f"{path}: line {number} is not a JSON object.")
        out.append((line, record))
    return out


class RunLog:
    """An append-only [JSON lines](https://jsonlines.org) log with one record per iteration.

    Each [`RunLog.append`][] writes one line, then flushes and fsyncs it, so after a crash the log
    holds every record that `append` returned from, plus at most one torn last line. Opening a log
    (`RunLog(path)`) cuts such a torn line off, so that new records start on a fresh line;
    [`RunLog.read`][] ignores it. Nothing else is ever removed: a resumed run appends a segment
    marker and continues, and [`RunLog.history`][] tells which records make up the run.

    **Arguments:**

    - `path`: the log file. It and its folder are created if missing; an existing log is appended
      to.
    """

    def __init__(self, path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        created = not self.path.exists()
        with open(self.path, "ab") as f:
            f.flush()
            os.fsync(f.fileno())
        if created:
            _fsync_dir(self.path.parent)
        self._drop_torn_tail()

    def _drop_torn_tail(self) -> None:
        data = self.path.read_bytes()
        if data and not data.endswith(b"\n"):
            keep = data.rfind(b"\n") + 1  # 0 when there is no complete line at all
            with open(self.path, "r+b") as f:
                f.truncate(keep)
                f.flush()
                os.fsync(f.fileno())

    def append(self, record: dict) -> None:
        """Append `record` as one JSON line, then flush and fsync.

        **Arguments:**

        - `record`: a dict of JSON-serializable values. NumPy / JAX arrays and scalars become
          (nested lists of) Python numbers via `ambujax.io.to_jsonable`, tuples become lists and
          non-finite floats (NaN, ±inf) become `null`. Give per-iteration records an
          `"iteration"` entry (an int), which [`RunLog.history`][] uses.

        **Returns:** nothing. Raises `TypeError` if `record` is not a dict or holds a value JSON
        can't represent.
        """
        if not isinstance(record, dict):
            raise TypeError(f"RunLog.append: a record must be a dict, got {type(record).__name__}.")
        line = _dumps(record)
        with open(self.path, "ab") as f:
            f.write(line.encode("utf-8") + b"\n")
            f.flush()
            os.fsync(f.fileno())

    @staticmethod
    def read(path) -> list[dict]:
        """Read the records of the log at `path`.

        **Arguments:**

        - `path`: a log written by [`RunLog`][].

        **Returns:** the list of records (dicts), in order. An unterminated last line (a write cut
        short by a crash) is ignored, as are blank lines. Raises `ValueError` if any other line is
        not a JSON object, and `FileNotFoundError` if there is no log.
        """
        return [rec for _, rec in _parse_lines(path, _complete_lines(path))]

    @staticmethod
    def history(path) -> list[dict]:
        """The per-iteration records of the run as it was continued, from the log at `path`.

        A run that is resumed appends a *segment marker* (a record with `"run_segment"` and
        `"start_iteration"` entries, see [`RunLog.segment_record`][]) and then the records of
        the iterations it computes again. Records are never removed from the file, so after a
        resume from a checkpoint at iteration N the log can hold records of iterations ≥ N twice:
        those of the interrupted segment, then the marker, then the new ones. This function
        replays the log: each marker drops the records of iterations ≥ its `start_iteration`
        gathered so far, so what is left is exactly what an uninterrupted run would have logged.

        **Arguments:**

        - `path`: a log written by [`RunLog`][].

        **Returns:** the records that have an integer `"iteration"` entry, in order, as the
        continued run saw them (markers and other records without an iteration are left out).
        Raises as [`RunLog.read`][].
        """
        kept: list[dict] = []
        for rec in RunLog.read(path):
            if "run_segment" in rec:
                start = rec.get("start_iteration")
                start = 0 if start is None else int(start)
                kept = [r for r in kept if r["iteration"] < start]
            elif isinstance(rec.get("iteration"), int) and not isinstance(rec["iteration"], bool):
                kept.append(rec)
        return kept

    def segment_record(self, start_iteration: int, **extra) -> dict:
        """The marker that opens a run segment, numbered after those already in the log.

        **Arguments:**

        - `start_iteration`: the first iteration this segment computes (0 for a fresh run, the
          restored checkpoint's iteration on resume).
        - `extra`: more JSON-serializable entries (e.g. the checkpoint resumed from).

        **Returns:** the dict `{"run_segment": k, "start_iteration": ..., "time_utc": ...,
        **extra}` (not yet appended; pass it to [`RunLog.append`][]). `k` is 0 in an empty log;
        otherwise one more than the highest marker in the log, or 1 when the log has records
        but no marker (a log written before markers existed).
        """
        records = RunLog.read(self.path)
        numbers = [int(r["run_segment"]) for r in records if "run_segment" in r]
        k = max(numbers) + 1 if numbers else (1 if records else 0)
        return {"run_segment": k, "start_iteration": int(start_iteration),
                "time_utc": _utc_now(), **extra}


# ------------------------------------------------------------------------------------------------
# Checkpoints
# ------------------------------------------------------------------------------------------------


def _is_key(dtype) -> bool:
    return jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key)


def _is_extended_float(dtype: np.dtype) -> bool:
    """ml_dtypes types (bfloat16, float8_*, int4, ...): NumPy kind 'V' but not a real void."""
    return (
        dtype.kind == "V"
        and dtype.names is None
        and not issubclass(dtype.type, np.void)
        and dtype.itemsize in (1, 2, 4, 8)
    )


def _leaf_dtype(leaf):
    """The dtype a leaf of a state or template has (arrays, ShapeDtypeStructs, Python scalars)."""
    dtype = getattr(leaf, "dtype", None)
    if dtype is not None and hasattr(leaf, "shape"):
        return dtype
    return np.asarray(leaf).dtype


def _leaf_shape(leaf) -> tuple:
    if hasattr(leaf, "shape") and hasattr(leaf, "dtype"):
        return tuple(leaf.shape)
    return tuple(np.shape(leaf))


def _treedef_str(treedef) -> str:
    # Static data printed with a memory address (e.g. a function stored in an equinox static
    # field) would differ between processes; compare the structure without the addresses.
    return re.sub(r" at 0x[0-9a-fA-F]+", " at 0x?", str(treedef))


def _encode_leaf(path_str: str, leaf) -> tuple[np.ndarray, dict]:
    """Host array to store and manifest entry for one leaf."""
    dtype = _leaf_dtype(leaf)
    if _is_key(dtype):
        data = np.asarray(jax.random.key_data(leaf))
        entry = {"dtype": str(dtype), "shape": list(leaf.shape),
                 "prng_impl": str(jax.random.key_impl(leaf)), "weak_type": False}
        return data, entry
    # JAX's weak typing (Python scalars, `jnp.asarray(1.0)`) decides dtype promotion, so it is
    # recorded and restored along with the bits.
    if isinstance(leaf, (int, float, complex)) and not isinstance(leaf, bool):
        weak = True
    else:
        weak = bool(getattr(leaf, "weak_type", False))
    arr = np.asarray(leaf)
    if arr.dtype.kind in "biufc":
        stored = arr
    elif _is_extended_float(arr.dtype):
        stored = arr.view(np.dtype(f"u{arr.dtype.itemsize}"))
    else:
        raise TypeError(
            f"save_checkpoint: leaf {path_str} has dtype {arr.dtype} ({type(leaf).__name__}); only "
            "numeric, boolean and PRNG-key leaves can be stored (no pickling). Filter the state "
            "first, e.g. with `equinox.filter(state, equinox.is_array)`."
        )
    entry = {"dtype": str(arr.dtype), "shape": list(arr.shape), "prng_impl": None,
             "weak_type": weak}
    return stored, entry


def save_checkpoint(path, state, meta: dict | None = None) -> Path:
    """Write the PyTree `state` and the metadata `meta` to the `.npz` file `path`, atomically.

    The archive holds one array per leaf (`leaf_00000`, ... in `jax.tree_util.tree_flatten`
    order) with its exact dtype and bits, and the JSON / text entries `__manifest__`, `__meta__`
    and `__treedef__` (see the module docstring). `None` subtrees are part of the structure and
    store nothing. The file is built in memory, written to a temporary file in the same folder,
    fsynced and renamed over `path` with `os.replace`; if anything fails the previous file at
    `path` is untouched and the temporary file is removed.

    **Arguments:**

    - `path`: the destination (conventionally ending in `.npz`; the name is used as given).
    - `state`: any PyTree whose leaves are JAX / NumPy arrays, NumPy scalars, Python `bool` /
      `int` / `float` / `complex` or typed PRNG keys (`jax.random.key`): e.g. design variables,
      an optax optimizer state, multipliers, PRNG keys and an iteration counter.
    - `meta`: a JSON-serializable dict (e.g. `{"iteration": 10, "config_hash": ...}`); arrays and
      NumPy scalars in it are converted with `ambujax.io.to_jsonable`, non-finite floats become
      `null`.

    **Returns:** `path` as a `Path`. Raises `TypeError` for a leaf that can't be stored without
    pickling (e.g. a string or a function) or for metadata that isn't JSON-serializable.
    """
    path = Path(path)
    meta = {} if meta is None else meta
    if not isinstance(meta, dict):
        raise TypeError(f"save_checkpoint: meta must be a dict, got {type(meta).__name__}.")
    meta_json = _dumps(meta)
    with_path, treedef = jax.tree_util.tree_flatten_with_path(state)
    arrays = {}
    leaves = []
    for i, (key_path, leaf) in enumerate(with_path):
        path_str = jax.tree_util.keystr(key_path) or "<root>"
        stored, entry = _encode_leaf(path_str, leaf)
        name = f"leaf_{i:05d}"
        arrays[name] = stored
        leaves.append({"name": name, "path": path_str, **entry})
    manifest = {"format": _FORMAT, "version": _VERSION, "leaves": leaves}
    arrays[_MANIFEST] = np.array(json.dumps(manifest))
    arrays[_META] = np.array(meta_json)
    arrays[_TREEDEF] = np.array(_treedef_str(treedef))
    buf = io.BytesIO()
    np.savez(buf, **arrays)  # only numeric and text arrays reach here: nothing is pickled
    atomic_write_bytes(path, buf.getvalue())
    _fsync_dir(path.parent)
    return path


class CheckpointDamaged(ValueError):
    """A checkpoint file that cannot be read as one: empty, truncated, not an NPZ archive, a
    failed CRC, missing or malformed entries, or entries that need pickle.

    A subclass of `ValueError`. [`Checkpointer.restore`][] skips such a file (with a
    [`RunFolderWarning`][]) and falls back to the previous checkpoint, whereas a readable
    checkpoint of another configuration (a plain `ValueError`) stops the resume.
    """


# What reading a damaged archive can raise: zipfile and zlib errors, an empty or short file
# (EOFError, OSError), NumPy's header parser and its refusal of pickled data (ValueError), and
# malformed manifests (KeyError, TypeError, IndexError).
_READ_ERRORS = (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError,
                TypeError, IndexError)


def _read_entry(npz, path, name) -> np.ndarray:
    if name not in npz.files:
        raise CheckpointDamaged(f"{path}: entry {name!r} is missing; the checkpoint is "
                                "incomplete.")
    try:
        return npz[name]
    except ValueError as e:  # object arrays need pickle, which is refused
        raise CheckpointDamaged(
            f"{path}: entry {name!r} could not be read without pickle ({e}); ambujax checkpoints "
            "never contain object arrays, so this file was not written by save_checkpoint."
        ) from None
    except _READ_ERRORS as e:  # a bad CRC, a truncated member, ...
        raise CheckpointDamaged(
            f"{path}: entry {name!r} is damaged ({type(e).__name__}: {e})."
        ) from None


def _read_text(npz, path, name) -> str:
    arr = _read_entry(npz, path, name)
    if arr.dtype.kind != "U" or arr.ndim != 0:
        raise CheckpointDamaged(f"{path}: entry {name!r} is not a text entry.")
    return str(arr[()])


def _read_json(npz, path, name):
    try:
        return json.loads(_read_text(npz, path, name))
    except json.JSONDecodeError as e:
        raise CheckpointDamaged(f"{path}: entry {name!r} is not valid JSON ({e.msg}).") from None


def _mismatch(path, what: str) -> ValueError:
    return ValueError(f"Checkpoint {path} does not match the template: {what}. {_RESUME_HINT}")


def _open_npz(path):
    try:
        return np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise
    except _READ_ERRORS as e:
        size = path.stat().st_size if path.exists() else 0
        raise CheckpointDamaged(
            f"{path} is not a readable NPZ archive ({size} bytes; {type(e).__name__}: {e}); it "
            "was cut short or overwritten."
        ) from None


def load_checkpoint(path, like, *, expect_meta: dict | None = None) -> tuple[Any, dict]:
    """Load a checkpoint written by [`save_checkpoint`][] into the structure of `like`.

    The template's leaves are compared with the checkpoint's: their number, the PyTree structure
    (`str(treedef)`), and each leaf's shape and dtype must all match; otherwise `ValueError` says
    what differs (naming the leaf by its key path) and what to do. The template's values are not
    used, so `like` can be a freshly initialized state or `jax.eval_shape(init, ...)` (a PyTree
    of `jax.ShapeDtypeStruct`s). The file is opened with `np.load(path, allow_pickle=False)`.

    **Arguments:**

    - `path`: the `.npz` checkpoint.
    - `like`: a template PyTree with the same structure, shapes and dtypes as the saved state.
      Python scalars in the template count as 0-d arrays of NumPy's default dtype for them
      (`float` → float64, `int` → int64, `bool` → bool).
    - `expect_meta`: optional dict of metadata entries that must equal the stored ones (e.g.
      `{"config_hash": config_hash(cfg)}`); compared after `ambujax.io.to_jsonable`. A
      fingerprint (an entry whose name ends in `hash`) that differs is reported by the short
      forms ([`short_hash`][]) of both.

    **Returns:** `(state, meta)`: the state with the template's structure, every leaf a JAX array
    of the stored dtype and bits, and the metadata dict. Leaves saved as Python scalars come
    back as weakly typed 0-d arrays (`int` → int64, `float` → float64 in 64-bit mode), 0-d
    weakly typed arrays keep their weak type (weakly typed arrays of higher rank, which are rare,
    come back strongly typed), and typed PRNG keys come back as typed keys of the stored
    implementation. Raises [`CheckpointDamaged`][] (a `ValueError`) for a file that cannot be
    read as a checkpoint (empty, truncated, random bytes, missing or malformed entries, pickled
    data), and a plain `ValueError` for a readable checkpoint that does not match (the
    template, `expect_meta`, the format version) or a 64-bit leaf while JAX's 64-bit mode is off
    (importing `ambujax` turns it on).
    """
    path = Path(path)
    like_with_path, like_treedef = jax.tree_util.tree_flatten_with_path(like)
    with _open_npz(path) as npz:
        try:
            files = npz.files
        except _READ_ERRORS as e:  # pragma: no cover - NpzFile reads the directory on open
            raise CheckpointDamaged(f"{path}: the archive's directory is damaged ({e}).") from None
        if _MANIFEST not in files:
            raise CheckpointDamaged(
                f"{path} is not an ambujax checkpoint (it has no {_MANIFEST!r}).")
        manifest = _read_json(npz, path, _MANIFEST)
        if not isinstance(manifest, dict) or manifest.get("format") != _FORMAT:
            raise CheckpointDamaged(
                f"{path} is not an ambujax checkpoint (no valid {_MANIFEST!r}).")
        if manifest.get("version") != _VERSION:
            raise ValueError(
                f"{path}: checkpoint format version {manifest.get('version')!r} is not supported "
                f"(this ambujax reads version {_VERSION}). {_RESUME_HINT}"
            )
        meta = _read_json(npz, path, _META)
        saved_treedef = _read_text(npz, path, _TREEDEF)
        entries = manifest.get("leaves")
        if not isinstance(meta, dict) or not isinstance(entries, list) or not all(
                isinstance(e, dict) and {"name", "path", "shape", "dtype", "prng_impl"} <= set(e)
                for e in entries):
            raise CheckpointDamaged(f"{path}: the manifest or the metadata is malformed.")

        if len(entries) != len(like_with_path):
            raise _mismatch(
                path,
                f"the checkpoint has {len(entries)} leaves, the template {len(like_with_path)}",
            )
        like_treedef_str = _treedef_str(like_treedef)
        if saved_treedef != like_treedef_str:
            raise _mismatch(
                path,
                f"the PyTree structure differs (checkpoint: {saved_treedef}; "
                f"template: {like_treedef_str})",
            )
        leaves = []
        for entry, (key_path, tmpl) in zip(entries, like_with_path):
            where = f"leaf {entry['path']}"
            t_shape, t_dtype = _leaf_shape(tmpl), str(_leaf_dtype(tmpl))
            if tuple(entry["shape"]) != t_shape:
                raise _mismatch(
                    path,
                    f"{where} has shape {tuple(entry['shape'])} in the checkpoint but {t_shape} "
                    "in the template",
                )
            if entry["dtype"] != t_dtype:
                raise _mismatch(
                    path,
                    f"{where} has dtype {entry['dtype']} in the checkpoint but {t_dtype} in the "
                    "template",
                )
            leaves.append(_decode_leaf(path, where, _read_entry(npz, path, entry["name"]), entry))

    if expect_meta:
        expected = to_jsonable(expect_meta)
        for key, value in expected.items():
            if meta.get(key) == value:
                continue
            if key.endswith("hash") and isinstance(value, str):
                raise ValueError(
                    f"Checkpoint {path} belongs to another configuration: its {key} is "
                    f"{short_hash(meta.get(key))}, this run's is {short_hash(value)}. "
                    f"{_RESUME_HINT}"
                )
            raise ValueError(
                f"Checkpoint {path} has {key} = {meta.get(key)!r}, expected {value!r}. "
                f"{_RESUME_HINT}"
            )
    return jax.tree_util.tree_unflatten(like_treedef, leaves), meta


def _decode_leaf(path, where, stored: np.ndarray, entry: dict):
    if entry["prng_impl"] is not None:
        try:
            out = jax.random.wrap_key_data(jnp.asarray(stored), impl=entry["prng_impl"])
        except (TypeError, ValueError) as e:
            raise CheckpointDamaged(f"{path}: {where} is not valid key data ({e}).") from None
        if str(out.dtype) != entry["dtype"] or tuple(out.shape) != tuple(entry["shape"]):
            raise CheckpointDamaged(
                f"{path}: {where} does not decode to a {entry['dtype']} key array.")
        return out
    dtype = np.dtype(jnp.dtype(entry["dtype"]))
    try:
        arr = stored if stored.dtype == dtype else stored.view(dtype)
    except ValueError as e:
        raise CheckpointDamaged(f"{path}: {where} cannot be viewed as {dtype} ({e}).") from None
    if arr.shape != tuple(entry["shape"]):
        raise CheckpointDamaged(
            f"{path}: {where} is stored with shape {arr.shape}, not {entry['shape']}.")
    out = jnp.asarray(arr)
    if entry.get("weak_type") and arr.ndim == 0:
        weak = jnp.asarray(arr.item())  # a Python scalar gives a weakly typed 0-d array
        if weak.dtype == dtype and np.asarray(weak).tobytes() == arr.tobytes():
            out = weak
    if out.dtype != dtype:
        raise ValueError(
            f"{path}: {where} is {dtype} but would load as {out.dtype}; enable JAX's 64-bit mode "
            "(`jax.config.update('jax_enable_x64', True)`, or import ambujax first)."
        )
    return out


class Checkpointer:
    """Periodic, rotated checkpoints `ckpt_{iteration:06d}.npz` in one folder.

    The folder belongs to one run (see [`open_run_folder`][]): a Checkpointer never deletes a
    checkpoint newer than the one it saves, and a damaged checkpoint is moved aside, not
    deleted.

    **Arguments:**

    - `folder`: where the checkpoints live (created on the first save).
    - `every`: save when `iteration % every == 0` (≥ 1).
    - `keep`: how many of the newest checkpoints to keep (≥ 1). After each successful save the
      ones older than the saved one, beyond the newest `keep` in all, are deleted (the current
      run's rotation).
    """

    def __init__(self, folder, every: int = 10, keep: int = 2):
        if int(every) < 1:
            raise ValueError(f"Checkpointer: every must be >= 1, got {every}.")
        if int(keep) < 1:
            raise ValueError(f"Checkpointer: keep must be >= 1, got {keep}.")
        self.folder = Path(folder)
        self.every = int(every)
        self.keep = int(keep)

    def path_for(self, iteration: int) -> Path:
        """**Returns:** the checkpoint path for `iteration`."""
        return self.folder / f"ckpt_{int(iteration):06d}.npz"

    def checkpoints(self) -> list[Path]:
        """**Returns:** the checkpoints in the folder, oldest (lowest iteration) first."""
        if not self.folder.is_dir():
            return []
        found = []
        for p in self.folder.iterdir():
            m = _CKPT_RE.match(p.name)
            if m and p.is_file():
                found.append((int(m.group(1)), p))
        return [p for _, p in sorted(found)]

    def maybe_save(self, iteration: int, state, meta: dict | None = None, *,
                   force: bool = False) -> Path | None:
        """Save `state` if `iteration % every == 0` or `force`, then rotate older checkpoints.

        `meta` is stored with an `"iteration"` entry set to `iteration`. After the save, the
        checkpoints with a lower iteration than `iteration` are deleted except the newest
        `keep - 1` of them. Checkpoints with a higher iteration are left alone.

        **Arguments:**

        - `iteration`: the current iteration (a non-negative int; the state saved should be the
          one to continue from after this iteration).
        - `state`, `meta`: as in [`save_checkpoint`][].
        - `force`: save regardless of `every` (e.g. at the end of a run or on SIGTERM).

        **Returns:** the path written, or `None` if nothing was saved.
        """
        iteration = int(iteration)
        if iteration < 0:
            raise ValueError(f"Checkpointer.maybe_save: iteration must be >= 0, got {iteration}.")
        if not force and iteration % self.every != 0:
            return None
        meta = dict(meta or {})
        if "iteration" in meta and to_jsonable(meta["iteration"]) != iteration:
            raise ValueError(
                f"Checkpointer.maybe_save: meta['iteration'] = {meta['iteration']!r} differs from "
                f"iteration = {iteration}."
            )
        meta["iteration"] = iteration
        path = save_checkpoint(self.path_for(iteration), state, meta)
        older = [p for p in self.checkpoints() if int(_CKPT_RE.match(p.name).group(1)) < iteration]
        for p in older[: max(0, len(older) - (self.keep - 1))]:
            p.unlink(missing_ok=True)
        _fsync_dir(self.folder)
        return path

    def latest(self) -> Path | None:
        """**Returns:** the newest (highest-iteration) checkpoint, or `None` if there is none."""
        found = self.checkpoints()
        return found[-1] if found else None

    def restore_good(self, like, *, expect_meta: dict | None = None
                     ) -> tuple[Any, dict, Path] | None:
        """Load the newest checkpoint that can be read, falling back past damaged ones.

        The checkpoints are tried newest first. One that raises [`CheckpointDamaged`][]
        (empty, truncated, random bytes, missing entries, ...) is moved aside with
        [`set_aside_damaged`][] (renamed `ckpt_NNNNNN.npz.damaged-<UTC time>`, kept in the folder)
        with a [`RunFolderWarning`][] naming it, and the next older one is tried. A readable
        checkpoint that does not match `like` or `expect_meta` raises at once (it belongs to
        another configuration: falling back to an older checkpoint of it would not help).

        **Arguments:** `like` and `expect_meta` as in [`load_checkpoint`][].

        **Returns:** `(state, meta, path)` of the checkpoint used, or `None` if the folder holds
        no checkpoint. Raises `ValueError` naming every file and its damage if there are
        checkpoints but none can be read.
        """
        found = self.checkpoints()
        if not found:
            return None
        damaged = []
        for path in reversed(found):
            try:
                state, meta = load_checkpoint(path, like, expect_meta=expect_meta)
            except CheckpointDamaged as e:
                older = [p for p in found if p not in damaged and p != path]
                action = (f"falling back to {older[-1].name}" if older else
                          "no older checkpoint is left")
                set_aside_damaged(path, e, action)
                damaged.append(path)
                continue
            return state, meta, path
        names = ", ".join(p.name for p in damaged)
        raise ValueError(
            f"No checkpoint in {self.folder} can be read ({names}: damaged, moved aside as "
            "*.damaged-<UTC time>); there is nothing to resume from. Start over by running "
            "without --resume and with --overwrite (Python: overwrite=True), which moves the "
            "earlier run aside."
        )

    def restore(self, like, *, expect_meta: dict | None = None) -> tuple[Any, dict] | None:
        """Load the newest good checkpoint into the structure of `like` (see
        [`Checkpointer.restore_good`][], which also returns the path used).

        **Arguments:** `like` and `expect_meta` as in [`load_checkpoint`][].

        **Returns:** `(state, meta)`, or `None` if the folder holds no checkpoint.
        """
        got = self.restore_good(like, expect_meta=expect_meta)
        return None if got is None else got[:2]


# ------------------------------------------------------------------------------------------------
# Run folders
# ------------------------------------------------------------------------------------------------


class RunFolderWarning(UserWarning):
    """A damaged checkpoint or chunk moved aside, or an earlier run moved aside by `overwrite`.
    The command line prints these on stderr as ``ambujax COMMAND: warning: ...``."""


def _utc_now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def _stamp() -> str:
    """UTC time for file names: 20250101T120000Z."""
    return datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%SZ")


def _free_name(folder: Path, name: str) -> Path:
    """`folder / name`, or `name-2`, `name-3`, ... if taken."""
    candidate, k = folder / name, 1
    while candidate.exists() or candidate.is_symlink():
        k += 1
        candidate = folder / f"{name}-{k}"
    return candidate


def short_hash(h) -> str:
    """**Returns:** the first 12 hex digits of a fingerprint ([`config_hash`][]), or
    `"none"` when there is none."""
    return "none" if not isinstance(h, str) or not h else h[:12]


def set_aside_damaged(path, reason, action: str) -> Path:
    """Rename a damaged checkpoint or chunk file `path` to `<name>.damaged-<UTC time>` in the
    same folder (no longer matched as a checkpoint; never deleted) and warn.

    **Arguments:**

    - `path`: the damaged file.
    - `reason`: why it is damaged (an exception or text), quoted in the warning.
    - `action`: what happens instead (e.g. `"falling back to ckpt_000020.npz"`).

    **Returns:** the new path. Emits a [`RunFolderWarning`][] naming the file, the reason, the
    new name and `action`.
    """
    path = Path(path)
    dest = _free_name(path.parent, f"{path.name}.damaged-{_stamp()}")
    os.replace(path, dest)
    _fsync_dir(path.parent)
    warnings.warn(f"{path} is damaged ({reason}); moved it to {dest.name} and {action}.",
                  RunFolderWarning, stacklevel=3)
    return dest


@dataclasses.dataclass(frozen=True)
class RunLayout:
    """What a kind of run writes into its folder, for [`run_evidence`][] and [`move_aside`][].

    **Arguments:**

    - `kind`: a word for messages (`"optimization"`, `"sweep"`).
    - `manifest`: the path, relative to the folder, of the run manifest (JSON, written by
      [`open_run_folder`][]).
    - `entries`: glob patterns of the top-level entries (files or folders) the run writes into
      its folder, manifest, log and checkpoints included. These are what `overwrite` moves
      aside; other files in the folder are left where they are.
    - `log`: the name of the run's log among `entries` (an empty log is no sign of a run), or
      `None`.
    - `resume_hint`: how to continue such a run, for messages.
    """

    kind: str
    manifest: str
    entries: tuple[str, ...]
    log: str | None = None
    resume_hint: str = "rerun with --resume (Python: resume=True)"


def run_evidence(folder, layout: RunLayout) -> list[str]:
    """What in `folder` shows that it holds a run of `layout`'s kind.

    A folder *holds a run* if it has any of the layout's entries, except an empty log and empty
    sub-folders: the manifest, a log with at least one byte, a checkpoint, or a result file.
    Earlier runs moved aside (`previous-*` folders) do not count.

    **Arguments:**

    - `folder`: the run folder (it need not exist).
    - `layout`: the [`RunLayout`][] of the run about to start.

    **Returns:** the evidence as short texts (e.g. `"log.jsonl (23 records)"`,
    `"checkpoints/ckpt_000020.npz"`), empty if the folder holds no run.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = []
    for p in _entries(folder, layout):
        if p.is_dir():
            inner = sorted(q for q in p.rglob("*") if q.is_file())
            if inner:
                shown = [str(q.relative_to(folder)) for q in inner[:3]]
                more = f" and {len(inner) - 3} more" if len(inner) > 3 else ""
                found.append(", ".join(shown) + more)
        elif p.name == layout.log:
            size = p.stat().st_size
            if size:
                try:
                    found.append(f"{p.name} ({len(_complete_lines(p))} records)")
                except (OSError, UnicodeDecodeError):
                    found.append(f"{p.name} ({size} bytes)")
        else:
            found.append(p.name)
    return found


def _entries(folder: Path, layout: RunLayout) -> list[Path]:
    seen, out = set(), []
    for pattern in layout.entries:
        for p in sorted(folder.glob(pattern)):
            if p.name not in seen and not p.name.startswith("previous-"):
                seen.add(p.name)
                out.append(p)
    return out


def move_aside(folder, layout: RunLayout) -> Path | None:
    """Move the entries of an earlier run (the layout's `entries` that exist) into
    `folder/previous-<UTC time>/` (e.g. `previous-20250101T120000Z`, with `-2`, ... appended if
    taken), by renaming: nothing is copied or deleted, every file keeps its bytes.

    **Arguments:**

    - `folder`: the run folder.
    - `layout`: the [`RunLayout`][] naming the run's entries.

    **Returns:** the new sub-folder, or `None` if there was nothing to move. Emits a
    [`RunFolderWarning`][] saying where the earlier run went.
    """
    folder = Path(folder)
    entries = _entries(folder, layout) if folder.is_dir() else []
    if not entries:
        return None
    dest = _free_name(folder, f"previous-{_stamp()}")
    dest.mkdir()
    for p in entries:
        os.replace(p, dest / p.name)
    _fsync_dir(dest)
    _fsync_dir(folder)
    warnings.warn(f"moved the earlier {layout.kind} run in {folder} "
                  f"({', '.join(p.name for p in entries)}) into {dest}.", RunFolderWarning,
                  stacklevel=3)
    return dest


def _read_manifest(path: Path) -> tuple[dict | None, str | None]:
    """(manifest, problem): the manifest dict or None, and why it can't be used, if so."""
    if not path.exists():
        return None, None
    try:
        rec = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        return None, f"{path.name} is damaged ({type(e).__name__})"
    if not isinstance(rec, dict):
        return None, f"{path.name} is damaged (not a JSON object)"
    return rec, None


def _fingerprint(manifest: dict | None) -> str | None:
    if manifest is None:
        return None
    # (a sweep.json written before run manifests has only sweep_hash)
    h = manifest.get("config_hash", manifest.get("sweep_hash"))
    return h if isinstance(h, str) else None


_OVERWRITE_HINT = ("to start over, rerun with --overwrite (Python: overwrite=True), which moves "
                   "the earlier run's files aside into a previous-<UTC time>/ folder (nothing "
                   "is deleted); or choose another folder")


def check_run_folder(folder, layout: RunLayout, fingerprint: str | None = None, *,
                     resume: bool = False, overwrite: bool = False,
                     resume_same: bool = False) -> str:
    """Decide what a run may do with `folder`, without changing anything (the rules of
    [`open_run_folder`][]).

    **Arguments:** as in [`open_run_folder`][]; `fingerprint` may be `None` (not known yet),
    which skips the comparisons with the manifest's.

    **Returns:** `"fresh"` (start a new run: the folder holds none), `"overwrite"` (start a
    new run after moving the earlier one aside) or `"resume"`. Raises `ValueError` naming the
    folder, what it holds and the fix when the run may not go ahead.
    """
    folder = Path(folder)
    if resume and overwrite:
        raise ValueError("resume and overwrite exclude each other: --resume continues the run "
                         f"in {folder}, --overwrite moves it aside and starts a new one.")
    evidence = run_evidence(folder, layout)
    manifest, problem = _read_manifest(folder / layout.manifest)
    stored = _fingerprint(manifest)
    hint = _OVERWRITE_HINT.format(folder=folder)
    if resume:
        if not evidence:
            raise ValueError(f"nothing to resume from: {folder} holds no {layout.kind} run (no "
                             f"{layout.manifest}, log or checkpoints). Run without --resume "
                             "(Python: resume=False) to start one.")
        if stored is not None and fingerprint is not None and stored != fingerprint:
            raise ValueError(
                f"{folder} holds the {layout.kind} run of another configuration (fingerprint "
                f"{short_hash(stored)} in {layout.manifest}; this run's is "
                f"{short_hash(fingerprint)}). Resume it with the configuration that started it; "
                f"{hint}.")
        return "resume"
    if not evidence:
        return "fresh"
    if overwrite:
        return "overwrite"
    if resume_same and stored is not None and stored == fingerprint:
        return "resume"
    shown = ", ".join(evidence[:4]) + (f" and {len(evidence) - 4} more" if len(evidence) > 4
                                        else "")
    if problem is not None:
        whose = f"; {problem}, so whose run it is is unknown"
    elif stored is None:
        whose = f"; it has no {layout.manifest}, so whose run it is is unknown"
    elif fingerprint is None:
        whose = f" of configuration {short_hash(stored)}"
    elif stored == fingerprint:
        whose = f" of this same configuration ({short_hash(stored)})"
    else:
        whose = (f" of another configuration ({short_hash(stored)}; this run's is "
                 f"{short_hash(fingerprint)})")
    cont = (f"to continue it, {layout.resume_hint}" if stored is None or fingerprint is None
            or stored == fingerprint else
            f"to continue it, {layout.resume_hint} with the configuration that started it")
    raise ValueError(f"{folder} already holds an earlier {layout.kind} run ({shown}){whose}. "
                     f"Refusing to start a new run there: {cont}; {hint}.")


LOCK_NAME = "run.lock"
"""The lock file of a run folder (`RunLock`); it is not evidence of a run (`run_evidence`)."""


class RunLock:
    """An exclusive operating-system lock on a run folder, held while one process writes it.

    The lock is `fcntl.flock` on ``folder/run.lock`` (created with the folder if missing; the
    file records the holder's process id, host and start time for the message). The operating
    system releases it when the holding process ends however it ends, so a lock file left by a
    killed process is stale by construction: the next run takes it. A second process asking
    for a held lock is refused at once (`ValueError`, one line naming the folder and the
    holder). Within one process the lock is re-entrant (the command line takes it before it
    builds the problem, the run takes it again): `acquire` and `release` count.
    Where `fcntl` does not exist (Windows) the lock does nothing.
    """

    _held: dict = {}  # resolved folder -> [fd, count], this process's locks

    def __init__(self, folder):
        self.folder = Path(folder)

    def acquire(self) -> "RunLock":
        key = str(self.folder.resolve())
        if key in RunLock._held:
            RunLock._held[key][1] += 1
            return self
        try:
            import fcntl
        except ImportError:  # no flock on this platform
            RunLock._held[key] = [None, 1]
            return self
        self.folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.folder / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.read(fd, 4096).decode("utf-8", "replace").strip() or "unknown"
            os.close(fd)
            raise ValueError(f"{self.folder} is in use by another ambujax run ({holder}); wait "
                             "for it to end (or stop it), then run again.") from None
        os.ftruncate(fd, 0)
        stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
        os.write(fd, f"process {os.getpid()} on {os.uname().nodename}, since {stamp}".encode())
        RunLock._held[key] = [fd, 1]
        return self

    def release(self) -> None:
        key = str(self.folder.resolve())
        entry = RunLock._held.get(key)
        if entry is None:
            return
        entry[1] -= 1
        if entry[1] > 0:
            return
        del RunLock._held[key]
        if entry[0] is not None:
            import fcntl

            fcntl.flock(entry[0], fcntl.LOCK_UN)
            os.close(entry[0])

    def __enter__(self) -> "RunLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def run_lock(folder) -> RunLock:
    """`RunLock(folder)`, to use as ``with run_lock(folder): ...``."""
    return RunLock(folder)


def open_run_folder(folder, layout: RunLayout, fingerprint: str, *, resume: bool = False,
                    overwrite: bool = False, resume_same: bool = False,
                    manifest_extra: dict | None = None, writer: bool = True
                    ) -> tuple[str, dict | None]:
    """Apply the run-folder rules to `folder` and prepare it for a run.

    The rules (one definition, used by `ambujax.analysis.optimize.optimize` and `ambujax.analysis.sweep.sweep`):

    - A folder *holds a run* when [`run_evidence`][] finds anything: the manifest, a non-empty
      log, checkpoints or result files of the layout.
    - A new run (`resume=False`) into a folder that holds a run is refused with a `ValueError`
      naming what it holds and both fingerprints' short forms, and saying to resume
      (`--resume`, or for `resume_same` layouts: rerun the same configuration) or to start over
      with `--overwrite` (Python: `overwrite=True`).
    - `overwrite=True` moves the earlier run's entries into `folder/previous-<UTC time>/`
      ([`move_aside`][]) and starts a new run; nothing is deleted.
    - With `resume_same=True` (sweeps), a folder whose manifest has the same fingerprint is
      resumed without asking.
    - `resume=True` needs a run in the folder (else `ValueError` naming the folder) whose
      manifest, if there is one, has the same fingerprint (else `ValueError` naming both).
    - A new run writes its manifest (atomically, `ambujax.io.write_json`) before anything else:
      `{"format": "ambujax-run", "version": 1, "kind", "config_hash", "created_utc",
      "ambujax_version", **manifest_extra}`.

    **Arguments:**

    - `folder`: the run folder (created if missing).
    - `layout`: the [`RunLayout`][] of the run's kind.
    - `fingerprint`: the run's [`config_hash`][].
    - `resume`, `overwrite`: the caller's choices (they exclude each other).
    - `resume_same`: resume implicitly when the folder's manifest has the same fingerprint.
    - `manifest_extra`: more entries for a new manifest.
    - `writer`: whether this process may change the folder (only process 0 of a multi-host run
      writes).

    **Returns:** `(mode, manifest)`: `mode` is `"fresh"` or `"resume"`, `manifest` the
    manifest now in force (`None` when resuming a folder that has none, e.g. one written before
    manifests existed: the caller checks its checkpoints and may then call
    [`write_manifest`][]).
    """
    folder = Path(folder)
    mode = check_run_folder(folder, layout, fingerprint, resume=resume, overwrite=overwrite,
                            resume_same=resume_same)
    if mode == "resume":
        return "resume", _read_manifest(folder / layout.manifest)[0]
    if writer:
        if mode == "overwrite":
            move_aside(folder, layout)
        manifest = write_manifest(folder, layout, fingerprint, manifest_extra)
    else:
        manifest = {"config_hash": fingerprint, **(manifest_extra or {})}
    return "fresh", manifest


def write_manifest(folder, layout: RunLayout, fingerprint: str,
                   extra: dict | None = None) -> dict:
    """Write the run manifest of `layout` into `folder` atomically (`ambujax.io.write_json`).

    **Returns:** the manifest dict written (see [`open_run_folder`][]).
    """
    from .. import __version__
    from .files import write_json

    manifest = {"format": "ambujax-run", "version": 1, "kind": layout.kind,
                "config_hash": fingerprint, "created_utc": _utc_now(),
                "ambujax_version": __version__, **(extra or {})}
    path = Path(folder) / layout.manifest
    write_json(path, manifest)
    _fsync_dir(path.parent)
    return manifest


def config_hash(obj) -> str:
    """A stable SHA-256 fingerprint of a JSON-serializable configuration.

    The configuration is converted with `ambujax.io.to_jsonable` and serialized with sorted keys,
    no whitespace and ASCII escapes, so the hash does not depend on dict order, the process or the
    platform. Note what the conversion identifies: tuples and lists hash alike, as do NaN and
    `None`, while `1` and `1.0` differ.

    **Arguments:**

    - `obj`: the configuration (dicts, lists, strings, numbers, bools, `None`, arrays).

    **Returns:** 64 lowercase hex digits. Raises `TypeError` if `obj` isn't JSON-serializable.
    """
    text = json.dumps(
        to_jsonable(obj), sort_keys=True, separators=(",", ":"), ensure_ascii=True,
        allow_nan=False,
    )
    return hashlib.sha256(text.encode("ascii")).hexdigest()
