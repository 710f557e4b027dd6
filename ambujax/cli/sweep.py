"""``ambujax sweep``: a ride over a grid or a Latin hypercube of any parameters
(`ambujax.analysis.sweep`); the progress, a line per chunk, on stderr."""

from __future__ import annotations

import json
from pathlib import Path

from ._common import Progress, check_out_folder, quantity, shown, status


def add_parser(sub) -> None:
    """Add ``ambujax sweep`` to the parser's subparsers."""
    p = sub.add_parser("sweep", help="evaluate a ride over a grid or a Latin hypercube "
                                            "of any parameters")
    p.add_argument("--config", type=Path, required=True, metavar="FILE",
                   help="sweep TOML file ([sweep] table and [[sweep.axis]] entries)")
    p.add_argument("--out", type=Path, default=None,
                   help="folder for sweep.nc, sweep.csv, heat maps and the chunk checkpoints "
                        "(a rerun with the same config resumes; another sweep is refused; "
                        "default: print only)")
    p.add_argument("--overwrite", action="store_true",
                   help="start afresh in --out even if it holds a sweep: its files are moved "
                        "into OUT/previous-<UTC time>/ first (nothing is deleted)")
    p.add_argument("--json", action="store_true", help="print the points as JSON")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar or status lines on stderr")
    p.set_defaults(handler=run)


def run(args) -> int:
    """Handler of ``ambujax sweep``: returns the exit code."""
    from ..io import recorder
    from ..io import to_jsonable
    from ..simulation import STATUS_OK, status_message
    from ..analysis.sweep import from_config, load_config, plot_heatmap, save, sweep
    from ..analysis.sweep.dataset import _columns, _info
    from ..analysis.sweep.run import _layout, _out_layout

    check_out_folder(args.out)
    cfg = load_config(args.config)
    run = from_config(cfg)

    out = None if args.out is None else Path(args.out)
    if out is not None:
        layout = _out_layout()
        if args.overwrite:
            recorder.move_aside(out, layout)
        elif recorder.run_evidence(out, layout) and not recorder.run_evidence(
                out / "checkpoints", _layout()):
            # Results without the chunks' manifest: whose they are can't be told.
            recorder.check_run_folder(out, layout, None)
    elif args.overwrite:
        raise ValueError("--overwrite needs --out (the folder whose earlier sweep to move "
                         "aside).")
    bar = progress = None
    if not args.no_progress:
        status("sweep", f"{run['method']} sweep: the first chunk computed compiles the ride "
                        "program (tens of seconds on a small machine); then a line per "
                        "chunk...")

        def bar(done, total):
            nonlocal progress
            if progress is None:
                progress = Progress(total, "sweep", unit="points", every=1)
            progress.update(done, notable=True)

    try:
        ds = sweep(run["case"], run["axes"], method=run["method"], samples=run["samples"],
                   seed=run["seed"], chunk_size=run["chunk_size"],
                   checkpoint_dir=None if out is None else out / "checkpoints",
                   progress=bar if bar is not None else False)
    finally:
        if progress is not None:
            progress.close()
    written = []
    if out is not None:
        written += [str(p) for p in save(ds, out, "sweep").values()]
        dims = list(ds["status"].dims)
        for var in run["heatmaps"]:
            if len(dims) != 2 or "sample" in dims:
                raise ValueError("[sweep] heatmaps needs a grid over exactly two axes; this "
                                 f"sweep has dimensions {dims}.")
            p = out / f"heatmap_{var}.png"
            plot_heatmap(ds, var, dims[0], dims[1], path=p)
            written.append(str(p))
    axis_names = [a.name for a in run["axes"]]
    cols = _columns(ds)
    n = ds.attrs["n_points"]
    rows = []
    for i in range(n):
        row = {a: float(cols[a][i]) for a in axis_names}
        for m in run["metrics"]:
            row[m] = str(cols[m][i]) if m == "reason" else float(cols[m][i])
        row["status"] = int(cols["status"][i])
        rows.append(row)
    if args.json:
        print(json.dumps(to_jsonable({"points": rows, "n_points": n,
                                      "n_failed": ds.attrs["n_failed"],
                                      "chunks_loaded": ds.attrs["chunks_loaded"],
                                      "wall_time_s": ds.attrs["wall_time_s"],
                                      "written": written})))
        return 0
    cols = axis_names + [m for m in run["metrics"] if m != "status"] + ["status"]
    widths = [max(12, len(c)) for c in cols]
    units = {c: "" if c in ("status", "reason") else _info(c)[0] for c in cols}
    print(f"sweep of {n} points ({ds.attrs['method']}), {ds.attrs['controller']} on "
          f"{ds.attrs['road']} at {quantity(3.6 * ds.attrs['speed'], 'km/h')}, "
          f"{ds.attrs['load']} load, {quantity(ds.attrs['duration'], 's')} rides; "
          f"{ds.attrs['n_failed']} failed; {quantity(ds.attrs['wall_time_s'], 's')}")
    print("  ".join(f"{c:>{w}}" for c, w in zip(cols, widths)))
    print("  ".join(f"{'(' + shown(None, units[c])[1] + ')' if units[c] else '':>{w}}"
                    for c, w in zip(cols, widths)))
    for row in rows[:200]:
        cells = [shown(row[c], units[c])[0] if isinstance(row[c], float) else str(row[c])
                 for c in cols]
        print("  ".join(f"{x:>{w}}" for x, w in zip(cells, widths)))
    if len(rows) > 200:
        print(f"... {len(rows) - 200} more rows in the CSV")
    failed = [r for r in rows if r["status"] != STATUS_OK]
    for r in failed[:10]:
        print(f"  failed: {', '.join(f'{a} = {quantity(r[a], units[a])}' for a in axis_names)}: "
              f"{status_message(r['status'])}")
    for p in written:
        print(f"wrote {p}")
    return 0
