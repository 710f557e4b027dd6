"""The wall times that README.md and ``--help`` quote, measured on this machine.

Runs, one after another in fresh processes (each compiles from cold, as a user's first run
does): the main job (``python studies/run_all.py``, what ``make demo`` runs after its
installation), ``ambujax bench --tiny`` and ``ambujax bench``; records each command's wall
time, exit code, the date, the machine's core count and its load average before and after (a
shared machine's load changes the figures by 2-4x), and writes them atomically to
``benchmarks/timings.json`` (and prints a Markdown table for benchmarks/README.md).

Run (repository root, the virtual environment active): ``python benchmarks/timings.py [--only
demo bench-tiny bench] [--out DIR]``. The main job writes into ``DIR/results`` (a temporary
folder by default), never into ``results/``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RECORD = Path(__file__).resolve().parent / "timings.json"


def commands(scratch: Path) -> dict:
    """name -> the command line it times."""
    return {
        "demo": [sys.executable, str(ROOT / "studies" / "run_all.py"), "--out",
                 str(scratch / "results")],
        "bench-tiny": [sys.executable, "-m", "ambujax.cli", "bench", "--tiny"],
        "bench": [sys.executable, "-m", "ambujax.cli", "bench"],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", default=None, choices=("demo", "bench-tiny", "bench"))
    ap.add_argument("--out", type=Path, default=None, help="folder for the runs' outputs")
    args = ap.parse_args(argv)
    scratch = args.out or Path(tempfile.mkdtemp(prefix="ambujax-timings-"))
    todo = commands(scratch)
    record = json.loads(RECORD.read_text()) if RECORD.is_file() else {"runs": {}}
    for name, cmd in todo.items():
        if args.only and name not in args.only:
            continue
        load0 = os.getloadavg()
        print(f"timing {name}: {' '.join(cmd)}", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        log = scratch / f"{name}.log"
        scratch.mkdir(parents=True, exist_ok=True)
        with open(log, "w") as f:
            rc = subprocess.run(cmd, cwd=ROOT, stdout=f, stderr=subprocess.STDOUT).returncode
        wall = time.perf_counter() - t0
        record["runs"][name] = {
            "command": " ".join(Path(c).name if i == 0 else c for i, c in enumerate(cmd)),
            "wall_s": round(wall, 1), "exit_code": rc,
            "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d"),
            "cores": os.cpu_count(), "load_before": [round(x, 2) for x in load0],
            "load_after": [round(x, 2) for x in os.getloadavg()], "log": str(log)}
        print(f"  {name}: {wall:.0f} s (exit {rc}; log {log})", file=sys.stderr, flush=True)
    tmp = RECORD.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(record, indent=2) + "\n")
    os.replace(tmp, RECORD)
    print("| command | wall time | date | cores | load average before (1 min) |")
    print("|---|---:|---|---:|---:|")
    for name, r in record["runs"].items():
        print(f"| `{name}` | {r['wall_s']:.0f} s | {r['date']} | {r['cores']} | "
              f"{r['load_before'][0]:.2f} |")
    return 0 if all(r["exit_code"] == 0 for r in record["runs"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
