"""A sweep over two processes joined by ``jax.distributed.initialize`` (one CPU device each,
collectives through gloo over the loopback) against the same sweep in this one process.

The two processes run ``_distributed_worker.py`` (see its docstring: six skyhook points on the
Watt hump, 0.6 s at 500 Hz, run twice into one checkpoint folder; the processes are given
different memory budgets and process 0 writes its checkpoints late). Each must see two global
devices and one local one, get the one-process results to rounding, use process 0's chunk size,
load on the rerun exactly the chunks process 0 wrote; only process 0 writes files.
"""

import importlib.util
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from ambujax.analysis import sweep as SW

ROOT = Path(__file__).resolve().parents[2]
WORKER = Path(__file__).with_name("_distributed_worker.py")
N_PROCESSES = 2
TIMEOUT_S = 300.0


def _worker_module():
    spec = importlib.util.spec_from_file_location("_ambujax_distributed_worker", WORKER)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _child_env() -> dict:
    """This process's environment (its XLA flags included), one CPU device per process."""
    flags = [f for f in os.environ.get("XLA_FLAGS", "").split()
             if "xla_force_host_platform_device_count" not in f]
    return dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT), XLA_FLAGS=" ".join(flags))


def _launch(out: Path, ckpt: Path) -> list:
    port = _free_port()
    procs = []
    for pid in range(N_PROCESSES):
        err = open(out / f"stderr_{pid}.txt", "w")
        procs.append((subprocess.Popen(
            [sys.executable, str(WORKER), str(port), str(pid), str(N_PROCESSES), str(out),
             str(ckpt)], env=_child_env(), stdout=subprocess.DEVNULL, stderr=err), err))
    return procs


def _wait(procs, out: Path):
    """Wait for every process; kill them all as soon as one fails or the time is up, and fail
    with their stderr."""
    deadline = time.monotonic() + TIMEOUT_S
    problem = None
    while problem is None and any(p.poll() is None for p, _ in procs):
        failed = [i for i, (p, _) in enumerate(procs) if p.poll() not in (None, 0)]
        if failed:
            problem = f"process {failed[0]} exited with status {procs[failed[0]][0].poll()}"
        elif time.monotonic() > deadline:
            problem = f"the processes did not finish in {TIMEOUT_S:g} s"
        else:
            time.sleep(0.2)
    for p, err in procs:
        if p.poll() is None:
            p.kill()
        p.wait()
        err.close()
    codes = [p.returncode for p, _ in procs]
    if problem is None and any(codes):
        problem = f"exit statuses {codes}"
    if problem is not None:
        tails = "\n".join(f"--- stderr of process {i} ---\n"
                          + (out / f"stderr_{i}.txt").read_text()[-3000:]
                          for i in range(len(procs)))
        pytest.fail(f"two-process sweep: {problem}\n{tails}")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """(what each process saw, the one-process reference, the output folder)."""
    out = tmp_path_factory.mktemp("distributed")
    ckpt = out / "checkpoints"
    procs = _launch(out, ckpt)
    try:
        w = _worker_module()
        assert jax.device_count() == 1 and jax.process_count() == 1
        ref = SW.sweep(SW.Case(**w.CASE_KW), w.AXES, chunk_size=w.CHUNK, progress=False)
    finally:
        _wait(procs, out)
    seen = []
    for pid in range(N_PROCESSES):
        with np.load(out / f"process_{pid}.npz") as f:
            seen.append((json.loads(str(f["info"])),
                         {k: f[k] for k in f.files if k != "info"}))
    return seen, ref, out, w


def test_processes_joined_one_device_each(runs):
    seen, ref, _, _ = runs
    assert ref.attrs["devices"] == 1
    for pid, (info, _) in enumerate(seen):
        assert info["process_index"] == pid and info["process_count"] == N_PROCESSES
        assert info["device_count"] == N_PROCESSES and info["local_device_count"] == 1
        assert info["first"]["devices"] == N_PROCESSES
        assert info["first"]["micro_batch"] == 1  # several CPU devices: one point at a time


def test_two_processes_equal_one_process(runs):
    seen, ref, _, _ = runs
    for pid, (_, arrays) in enumerate(seen):
        for run in ("first", "again"):
            for k in SW.sweep_outputs():
                got = arrays[f"{run}_{k}"]
                assert got.shape == ref[k].shape, (pid, run, k)
                if k == "status":
                    np.testing.assert_array_equal(got, ref[k].values)
                else:
                    # one point per call on each process against a vmap of four: to rounding
                    np.testing.assert_allclose(got, ref[k].values, rtol=1e-12, atol=0,
                                               err_msg=f"process {pid}, {run} sweep, {k}")
    # The points differ (the sweep did not evaluate one point six times).
    assert len(np.unique(ref["a_w"].values)) == ref["a_w"].size


def test_process_0_chunk_size_and_checkpoints_for_all(runs):
    seen, _, _, w = runs
    for info, _ in seen:
        # Process 0's budget gives chunks of CHUNK, process 1's alone would give CHUNK / 2.
        assert info["first"]["chunk_size"] == w.CHUNK and info["first"]["n_chunks"] == 2
        assert info["first"]["chunks_computed"] == 2 and info["first"]["chunks_loaded"] == 0
        # The rerun loads both chunks on every process, the one written late included.
        assert info["again"] == {"chunks_loaded": 2, "chunks_computed": 0}


def test_only_process_0_writes(runs):
    seen, _, out, w = runs
    assert [info["checkpoint_writes"] for info, _ in seen] == [2, 0]
    assert [info["manifest_writes"] for info, _ in seen] == [1, 0]  # the rerun resumes
    names = sorted(p.name for p in (out / "checkpoints").iterdir())
    assert names == ["chunk_000000.npz", "chunk_000001.npz", "run.lock", "sweep.json"]
    manifest = json.loads((out / "checkpoints" / "sweep.json").read_text())
    assert manifest["chunk_size"] == w.CHUNK and manifest["n_points"] == 6
    assert sorted(p.name for p in (out / "files_0").iterdir()) == ["sweep.csv", "sweep.nc"]
    assert len((out / "files_0" / "sweep.csv").read_text().splitlines()) == 1 + 6
    assert not (out / "files_1").exists()
