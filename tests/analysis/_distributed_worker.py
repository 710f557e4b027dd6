"""One process of the two-process sweep of ``tests/analysis/test_distributed.py``.

``python _distributed_worker.py PORT PROCESS_ID NUM_PROCESSES OUT_DIR CHECKPOINT_DIR``: joins
the other processes through ``jax.distributed.initialize`` (coordinator on 127.0.0.1:PORT, CPU
collectives through gloo), runs the sweep of `CASE_KW` over `AXES` twice into the shared
`CHECKPOINT_DIR` (the first computes every chunk, the second must load them all), saves the
first result with `ambujax.analysis.sweep.save` into ``OUT_DIR/files_<PROCESS_ID>`` (which
only process 0 may create), and writes what this process saw — device counts, the sweeps'
attributes, how many checkpoints and manifests it wrote, every output of both sweeps — to
``OUT_DIR/process_<PROCESS_ID>.npz``.

Two things differ between the processes, as they can between hosts, and the sweep must agree
on them all the same:

* the memory each host offers: every point is made to take one byte and process 0's memory
  budget is `CHUNK` bytes, the others' half of it, so that each process alone would pick
  another chunk size (process 0's must be used everywhere);
* timing: process 0 writes every checkpoint `WRITE_DELAY_S` late, so that the others start the
  second sweep while its last chunk is not on disk yet (they must load the chunks process 0
  loads: a process computing a chunk that the others loaded would wait for them for ever).

The test imports `CASE_KW`, `AXES` and `CHUNK` from here for its one-process reference.
"""

from __future__ import annotations

import json
import os
import sys

CASE_KW = dict(road="watt", controller="skyhook", duration=0.6, dt=2e-3)
AXES = {"skyhook.gain": [500.0, 3000.0, 1e4], "motor.peak_force": [150.0, 1488.0]}
CHUNK = 4  # 6 points in chunks of 4: two chunks, the second one padded
WRITE_DELAY_S = 1.0


def main(argv) -> int:
    port, pid, nproc, out_dir, ckpt = argv
    pid, nproc = int(pid), int(nproc)
    os.environ["JAX_PLATFORMS"] = "cpu"

    import jax

    jax.config.update("jax_enable_x64", True)  # ambujax.use_float64, before any array
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    # Before importing ambujax: importing it creates arrays, which starts JAX's backends.
    jax.distributed.initialize(coordinator_address=f"127.0.0.1:{port}", num_processes=nproc,
                               process_id=pid, initialization_timeout=120)

    import time

    import numpy as np

    import ambujax
    from ambujax.analysis import sweep as SW
    from ambujax.analysis.sweep import run as SWR
    from ambujax.io import recorder

    ambujax.use_float64()
    SWR._bytes_per_point = lambda *args: 1
    SWR.default_memory_budget = lambda devices=None: CHUNK if pid == 0 else CHUNK // 2
    writes = {"checkpoints": 0, "manifests": 0}
    save_checkpoint, write_manifest = recorder.save_checkpoint, recorder.write_manifest

    def counted_checkpoint(*args, **kwargs):
        writes["checkpoints"] += 1
        time.sleep(WRITE_DELAY_S if pid == 0 else 0.0)
        return save_checkpoint(*args, **kwargs)

    def counted_manifest(*args, **kwargs):
        writes["manifests"] += 1
        return write_manifest(*args, **kwargs)

    recorder.save_checkpoint, recorder.write_manifest = counted_checkpoint, counted_manifest

    case = SW.Case(**CASE_KW)
    first = SW.sweep(case, AXES, progress=False, checkpoint_dir=ckpt)
    again = SW.sweep(case, AXES, progress=False, checkpoint_dir=ckpt)
    SW.save(first, os.path.join(out_dir, f"files_{pid}"))  # process 0's only
    info = {"process_index": jax.process_index(), "process_count": jax.process_count(),
            "device_count": jax.device_count(), "local_device_count": jax.local_device_count(),
            "checkpoint_writes": writes["checkpoints"], "manifest_writes": writes["manifests"],
            "first": {k: int(first.attrs[k]) for k in ("devices", "chunk_size", "n_chunks",
                                                        "chunks_loaded", "chunks_computed",
                                                        "micro_batch")},
            "again": {k: int(again.attrs[k]) for k in ("chunks_loaded", "chunks_computed")}}
    arrays = {f"first_{k}": first[k].values for k in SW.sweep_outputs()}
    arrays.update({f"again_{k}": again[k].values for k in SW.sweep_outputs()})
    np.savez(os.path.join(out_dir, f"process_{pid}.npz"), info=json.dumps(info), **arrays)
    jax.distributed.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
