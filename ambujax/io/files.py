"""Writing results: atomically, in open formats (JSON, CSV)."""

from __future__ import annotations

import csv
import io
import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write `data` to `path` atomically: a temporary file in the same folder, then rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        # mkstemp creates the file private (0600); give it the permissions an ordinary new
        # file would get under the process's umask, so reports can be shared.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def to_jsonable(obj):
    """Convert arrays and numpy scalars to plain Python; non-finite floats become None."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if hasattr(obj, "shape") or isinstance(obj, (np.generic,)):
        arr = np.asarray(obj)
        if arr.ndim == 0:
            return to_jsonable(arr.item())
        return [to_jsonable(v) for v in arr.tolist()]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_json(path, obj) -> Path:
    return atomic_write_text(path, json.dumps(to_jsonable(obj), indent=2) + "\n")


def write_csv(path, columns: dict) -> Path:
    """Write equal-length 1-D columns (name -> array) as CSV with a header row."""
    names = list(columns)
    arrays = [np.asarray(columns[n]).reshape(-1) for n in names]
    lengths = {a.shape[0] for a in arrays}
    if len(lengths) != 1:
        raise ValueError(f"write_csv: columns have different lengths {sorted(lengths)}.")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(names)
    for row in zip(*arrays):
        w.writerow([repr(float(v)) for v in row])
    return atomic_write_text(path, buf.getvalue())


def check_writable(folder, option: str = "--out") -> Path:
    """Raise `ValueError` unless files can be created in `folder` or, where it does not exist
    yet, in its nearest existing parent (where it will be made). A probe file is created and
    removed again, so a read-only file system or folder is found whoever runs the command (the
    permission bits alone do not bind root). `option` names the input in the message. Returns
    the folder probed. Cheap: call it before any heavy compute, so that no computed result is
    lost to an output folder that cannot be written."""
    folder = Path(folder)
    probe_in = folder
    while not probe_in.exists() and probe_in.parent != probe_in:
        probe_in = probe_in.parent
    if not probe_in.is_dir():
        raise ValueError(f"{option} {folder}: {probe_in} is a file, not a folder; give a folder "
                         "for the results.")
    try:
        fd, probe = tempfile.mkstemp(prefix=".ambujax-write-check-", dir=probe_in)
        os.close(fd)
        os.remove(probe)
    except OSError as e:
        raise ValueError(f"{option} {folder}: cannot write into {probe_in} ({e.strerror or e}); "
                         "give a folder you can write to.") from None
    return probe_in


def read_toml(path, what: str = "config file") -> tuple[Path, dict]:
    """Read a TOML file (`what` names its kind in messages); a missing file or bad TOML raises
    `ValueError` naming the file."""
    import tomllib

    path = Path(path)
    try:
        return path, tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{what} {path} does not exist.") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{what} {path} is not valid TOML: {e}") from None


def check_keys(path, section: str, got, allowed) -> None:
    """Raise `ValueError` naming every key of `got` not in `allowed` (and the allowed ones)."""
    bad = sorted(set(got) - set(allowed))
    if bad:
        raise ValueError(f"{path}: unknown key(s) {', '.join(bad)} in {section}; allowed: "
                         f"{', '.join(sorted(allowed))}.")
