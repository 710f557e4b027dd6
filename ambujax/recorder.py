"""Recording and checkpointing long design runs, so they can be interrupted and resumed.

Two pieces of state leave a design run: a log of what each iteration did ([`RunLog`][]) and the
full state needed to continue ([`save_checkpoint`][] / [`load_checkpoint`][], rotated by
[`Checkpointer`][]). [`config_hash`][] fingerprints the configuration, so that a resumed run can
refuse a checkpoint that another configuration wrote.

**Guarantees.**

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

import hashlib
import io
import json
import os
import re
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .io import atomic_write_bytes, atomic_write_text, to_jsonable

__all__ = [
    "RunLog",
    "save_checkpoint",
    "load_checkpoint",
    "Checkpointer",
    "config_hash",
]

_FORMAT = "ambujax-checkpoint"
_VERSION = 1
_MANIFEST = "__manifest__"
_META = "__meta__"
_TREEDEF = "__treedef__"
_RESUME_HINT = (
    "The checkpoint was written by a different configuration or code version; delete it or run "
    "without --resume."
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
    [`RunLog.read`][] ignores it.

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
          non-finite floats (NaN, ±inf) become `null`. Keep an `"iteration"` entry (an int) if
          [`RunLog.truncate_after`][] is to be used.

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

    def truncate_after(self, iteration: int) -> None:
        """Keep only the records with `record["iteration"] <= iteration`, rewriting atomically.

        Used on resume, so that the log ends where the restored checkpoint does. Kept lines are
        copied byte for byte. Records without an `"iteration"` entry (e.g. a header written before
        the first iteration) are kept.

        **Arguments:**

        - `iteration`: the last iteration to keep (usually the checkpoint's).

        **Returns:** nothing.
        """
        kept = [
            line
            for line, rec in _parse_lines(self.path, _complete_lines(self.path))
            if rec.get("iteration") is None or rec["iteration"] <= iteration
        ]
        atomic_write_text(self.path, "".join(line + "\n" for line in kept))
        _fsync_dir(self.path.parent)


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


def _read_entry(npz, path, name) -> np.ndarray:
    if name not in npz.files:
        raise ValueError(f"{path}: entry {name!r} is missing; the checkpoint is incomplete.")
    try:
        return npz[name]
    except ValueError as e:  # object arrays need pickle, which is refused
        raise ValueError(
            f"{path}: entry {name!r} could not be read without pickle ({e}); ambujax checkpoints "
            "never contain object arrays, so this file was not written by save_checkpoint."
        ) from None


def _read_text(npz, path, name) -> str:
    arr = _read_entry(npz, path, name)
    if arr.dtype.kind != "U" or arr.ndim != 0:
        raise ValueError(f"{path}: entry {name!r} is not a text entry.")
    return str(arr[()])


def _mismatch(path, what: str) -> ValueError:
    return ValueError(f"Checkpoint {path} does not match the template: {what}. {_RESUME_HINT}")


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
      `{"config_hash": config_hash(cfg)}`); compared after `ambujax.io.to_jsonable`.

    **Returns:** `(state, meta)`: the state with the template's structure, every leaf a JAX array
    of the stored dtype and bits, and the metadata dict. Leaves saved as Python scalars come
    back as weakly typed 0-d arrays (`int` → int64, `float` → float64 in 64-bit mode), 0-d
    weakly typed arrays keep their weak type (weakly typed arrays of higher rank, which are rare,
    come back strongly typed), and typed PRNG keys come back as typed keys of the stored
    implementation. Raises
    `ValueError` for a mismatch, a file that is not an ambujax checkpoint, or a 64-bit leaf while
    JAX's 64-bit mode is off (importing `ambujax` turns it on).
    """
    path = Path(path)
    like_with_path, like_treedef = jax.tree_util.tree_flatten_with_path(like)
    with np.load(path, allow_pickle=False) as npz:
        if _MANIFEST not in npz.files:
            raise ValueError(f"{path} is not an ambujax checkpoint (it has no {_MANIFEST!r}).")
        try:
            manifest = json.loads(_read_text(npz, path, _MANIFEST))
        except json.JSONDecodeError:
            manifest = None
        if not isinstance(manifest, dict) or manifest.get("format") != _FORMAT:
            raise ValueError(f"{path} is not an ambujax checkpoint (no valid {_MANIFEST!r}).")
        if manifest.get("version") != _VERSION:
            raise ValueError(
                f"{path}: checkpoint format version {manifest.get('version')!r} is not supported "
                f"(this ambujax reads version {_VERSION}). {_RESUME_HINT}"
            )
        meta = json.loads(_read_text(npz, path, _META))
        saved_treedef = _read_text(npz, path, _TREEDEF)
        entries = manifest["leaves"]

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
            if meta.get(key) != value:
                raise ValueError(
                    f"Checkpoint {path} has {key} = {meta.get(key)!r}, expected {value!r}. "
                    f"{_RESUME_HINT}"
                )
    return jax.tree_util.tree_unflatten(like_treedef, leaves), meta


def _decode_leaf(path, where, stored: np.ndarray, entry: dict):
    if entry["prng_impl"] is not None:
        out = jax.random.wrap_key_data(jnp.asarray(stored), impl=entry["prng_impl"])
        if str(out.dtype) != entry["dtype"] or tuple(out.shape) != tuple(entry["shape"]):
            raise ValueError(f"{path}: {where} does not decode to a {entry['dtype']} key array.")
        return out
    dtype = np.dtype(jnp.dtype(entry["dtype"]))
    arr = stored if stored.dtype == dtype else stored.view(dtype)
    if arr.shape != tuple(entry["shape"]):
        raise ValueError(f"{path}: {where} is stored with shape {arr.shape}, not {entry['shape']}.")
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

    **Arguments:**

    - `folder`: where the checkpoints live (created on the first save).
    - `every`: save when `iteration % every == 0` (≥ 1).
    - `keep`: how many of the newest checkpoints to keep (≥ 1). After each successful save the
      older ones beyond `keep` are deleted, and so are any with a higher iteration than the one
      just saved (left over from an abandoned run in the same folder).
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
        """Save `state` if `iteration % every == 0` or `force`, then delete old checkpoints.

        `meta` is stored with an `"iteration"` entry set to `iteration`. After the save, the
        checkpoints older than the newest `keep` are deleted, and so are any with a higher
        iteration (they belong to an abandoned run, and `latest()` would pick them otherwise).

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
        older, newer = [], []
        for p in self.checkpoints():
            n = int(_CKPT_RE.match(p.name).group(1))
            if n < iteration:
                older.append(p)
            elif n > iteration:
                newer.append(p)
        # Checkpoints past `iteration` belong to an abandoned run (e.g. a fresh start in the same
        # folder); left in place, `latest()` would resume from them.
        for p in newer + older[: max(0, len(older) - (self.keep - 1))]:
            p.unlink(missing_ok=True)
        _fsync_dir(self.folder)
        return path

    def latest(self) -> Path | None:
        """**Returns:** the newest (highest-iteration) checkpoint, or `None` if there is none."""
        found = self.checkpoints()
        return found[-1] if found else None

    def restore(self, like, *, expect_meta: dict | None = None) -> tuple[Any, dict] | None:
        """Load the newest checkpoint into the structure of `like`.

        **Arguments:** `like` and `expect_meta` as in [`load_checkpoint`][].

        **Returns:** `(state, meta)`, or `None` if the folder holds no checkpoint.
        """
        path = self.latest()
        if path is None:
            return None
        return load_checkpoint(path, like, expect_meta=expect_meta)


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
