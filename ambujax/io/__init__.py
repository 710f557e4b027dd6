"""Files: results written atomically in open formats (`files`: JSON, CSV, TOML input) and the
run records of long runs (`recorder`: manifests, append-only logs, NPZ checkpoints, run folders
that are never overwritten)."""

from . import recorder as recorder
from .files import atomic_write_bytes as atomic_write_bytes
from .files import atomic_write_text as atomic_write_text
from .files import check_keys as check_keys
from .files import check_writable as check_writable
from .files import read_toml as read_toml
from .files import to_jsonable as to_jsonable
from .files import write_csv as write_csv
from .files import write_json as write_json
