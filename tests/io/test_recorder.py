"""Tests of ambujax.io.recorder: run log, atomic checkpoints, bitwise resume, no pickle."""

import json
import os
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from ambujax.io import recorder as R


# ------------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------------


def _params():
    return {
        "gains": jnp.array([1.5, -2.25, 3.0], dtype=jnp.float64),
        "matrix": jnp.arange(6.0, dtype=jnp.float64).reshape(2, 3) / 7.0,
        "scalar": jnp.asarray(0.1, dtype=jnp.float64),
        "count": jnp.asarray(7, dtype=jnp.int32),
    }


def _loss(p):
    return (jnp.sum((p["gains"] - jnp.array([0.3, 0.2, -0.1])) ** 2)
            + jnp.sum(p["matrix"] ** 2) + (p["scalar"] - 2.0) ** 2)


def _float_part(p):
    return {k: v for k, v in p.items() if k != "count"}


def _optimizer_state(steps=3):
    """A realistic state: params, a stepped optax.adam state, a legacy PRNG key, a counter."""
    opt = optax.adam(1e-2)
    params = _float_part(_params())
    opt_state = opt.init(params)
    for _ in range(steps):
        grads = jax.grad(_loss)(params)
        updates, opt_state = opt.update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
    return {
        "params": params,
        "opt_state": opt_state,
        "key": jax.random.split(jax.random.PRNGKey(42))[1],
        "count": jnp.asarray(steps, dtype=jnp.int32),
        "multipliers": np.array([0.5, np.nan, -0.0]),
        "unused": None,
    }


def _assert_bit_identical(a, b):
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    assert ta == tb
    assert len(la) == len(lb)
    for x, y in zip(la, lb):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype
        assert x.shape == y.shape
        # compare bits, so NaN payloads and -0.0 count too
        assert x.tobytes() == y.tobytes()


# ------------------------------------------------------------------------------------------------
# checkpoints
# ------------------------------------------------------------------------------------------------


def test_round_trip_optax_state_bit_identical(tmp_path):
    state = _optimizer_state()
    path = R.save_checkpoint(tmp_path / "c.npz", state, {"iteration": 3, "note": "x"})
    like = jax.tree_util.tree_map(jnp.zeros_like, state)
    restored, meta = R.load_checkpoint(path, like)
    assert meta == {"iteration": 3, "note": "x"}
    assert jax.tree_util.tree_structure(restored) == jax.tree_util.tree_structure(state)
    ls, lr = jax.tree_util.tree_leaves(state), jax.tree_util.tree_leaves(restored)
    for s, r in zip(ls, lr):
        assert isinstance(r, jax.Array)
        assert np.asarray(r).dtype == np.asarray(s).dtype
        assert np.array_equal(np.asarray(r), np.asarray(s), equal_nan=True)
    _assert_bit_identical(state, restored)
    dtypes = {str(np.asarray(x).dtype) for x in lr}
    assert {"float64", "int32", "uint32"} <= dtypes
    assert restored["key"].dtype == jnp.uint32
    assert restored["opt_state"][0].count.dtype == jnp.int32
    assert restored["unused"] is None


def test_archive_is_plain_npz_with_named_leaves(tmp_path):
    state = {"b": jnp.ones((2,)), "a": np.int32(3)}
    path = R.save_checkpoint(tmp_path / "c.npz", state, {"h": "abc"})
    with np.load(path, allow_pickle=False) as z:
        assert sorted(z.files) == ["__manifest__", "__meta__", "__treedef__",
                                   "leaf_00000", "leaf_00001"]
        assert z["leaf_00000"].dtype == np.int32  # "a" sorts first in a dict
        assert json.loads(str(z["__meta__"][()])) == {"h": "abc"}
        assert str(z["__treedef__"][()]) == str(jax.tree_util.tree_structure(state))
        manifest = json.loads(str(z["__manifest__"][()]))
    assert [e["path"] for e in manifest["leaves"]] == ["['a']", "['b']"]


def test_typed_key_bfloat16_and_python_scalars(tmp_path):
    state = {
        "key": jax.random.key(3),
        "keys": jax.random.split(jax.random.key(5, impl="rbg"), 4),
        "half": jnp.array([1.0, -3.5, 1e-3], dtype=jnp.bfloat16),
        "lr": 1e-3,
        "step": 12,
        "flag": True,
    }
    R.save_checkpoint(tmp_path / "c.npz", state, {})
    restored, _ = R.load_checkpoint(tmp_path / "c.npz", state)
    assert restored["key"].dtype == state["key"].dtype
    assert restored["keys"].dtype == state["keys"].dtype
    assert restored["keys"].shape == (4,)
    assert np.array_equal(jax.random.key_data(restored["keys"]),
                          jax.random.key_data(state["keys"]))
    assert np.array_equal(jax.random.normal(restored["key"], (3,)),
                          jax.random.normal(state["key"], (3,)))
    assert restored["half"].dtype == jnp.bfloat16
    assert np.asarray(restored["half"]).tobytes() == np.asarray(state["half"]).tobytes()
    # Python scalars come back as (weakly typed) 0-d arrays of NumPy's default dtype
    assert restored["lr"].shape == () and restored["lr"].dtype == jnp.float64
    assert float(restored["lr"]) == 1e-3 and restored["lr"].weak_type
    assert restored["step"].dtype == jnp.int64 and int(restored["step"]) == 12
    assert restored["flag"].dtype == jnp.bool_ and bool(restored["flag"])


def test_weak_type_is_restored(tmp_path):
    # jnp.asarray(<python float>) is weakly typed: it does not promote float32 arrays to float64.
    state = {"scale": jnp.asarray(0.1), "strong": jnp.asarray(np.float64(0.1)),
             "nan": jnp.asarray(-0.0)}
    assert state["scale"].weak_type and not state["strong"].weak_type
    R.save_checkpoint(tmp_path / "c.npz", state, {})
    restored, _ = R.load_checkpoint(tmp_path / "c.npz", state)
    assert restored["scale"].weak_type and not restored["strong"].weak_type
    assert restored["nan"].weak_type and np.signbit(restored["nan"])
    x = jnp.ones(3, jnp.float32)
    assert (restored["scale"] * x).dtype == (state["scale"] * x).dtype == jnp.float32
    assert (restored["strong"] * x).dtype == jnp.float64
    _assert_bit_identical(state, restored)


def test_eval_shape_template(tmp_path):
    state = _optimizer_state()
    R.save_checkpoint(tmp_path / "c.npz", state, {})
    like = jax.eval_shape(lambda: state)
    restored, _ = R.load_checkpoint(tmp_path / "c.npz", like)
    _assert_bit_identical(state, restored)


def test_resume_is_bitwise_identical_to_uninterrupted_run(tmp_path):
    opt = optax.adam(1e-2)

    @jax.jit
    def step(params, opt_state):
        grads = jax.grad(_loss)(params)
        updates, opt_state = opt.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state

    def fresh():
        params = _float_part(_params())
        return params, opt.init(params)

    params, opt_state = fresh()
    for _ in range(20):
        params, opt_state = step(params, opt_state)
    straight = params

    params, opt_state = fresh()
    for _ in range(10):
        params, opt_state = step(params, opt_state)
    ckpt = R.Checkpointer(tmp_path, every=10)
    ckpt.maybe_save(10, {"params": params, "opt_state": opt_state}, {"config_hash": "h"})
    del params, opt_state

    like_params, like_opt = fresh()  # a fresh template, as a new process would build
    (state, meta) = ckpt.restore({"params": like_params, "opt_state": like_opt},
                                 expect_meta={"config_hash": "h"})
    assert meta["iteration"] == 10
    params, opt_state = state["params"], state["opt_state"]
    for _ in range(10):
        params, opt_state = step(params, opt_state)

    for k in straight:
        assert params[k].dtype == straight[k].dtype
        assert np.array_equal(np.asarray(params[k]), np.asarray(straight[k])), k
    # the run did move the parameters (so equality is not trivial)
    assert not np.array_equal(np.asarray(straight["gains"]), np.asarray(_params()["gains"]))


@pytest.fixture
def saved(tmp_path):
    state = {"x": jnp.zeros((3,), jnp.float64), "n": jnp.asarray(0, jnp.int32)}
    path = R.save_checkpoint(tmp_path / "c.npz", state, {"iteration": 0})
    return path, state


def test_mismatch_shape(saved):
    path, state = saved
    like = {**state, "x": jnp.zeros((4,), jnp.float64)}
    with pytest.raises(ValueError, match=r"leaf \['x'\] has shape \(3,\) in the checkpoint but "
                                         r"\(4,\) in the template") as e:
        R.load_checkpoint(path, like)
    assert "without --resume and with --overwrite" in str(e.value)
    assert "delete it" not in str(e.value)  # the advice is never to delete a run


def test_mismatch_dtype(saved):
    path, state = saved
    like = {**state, "n": jnp.asarray(0, jnp.int64)}
    with pytest.raises(ValueError, match=r"leaf \['n'\] has dtype int32 in the checkpoint but "
                                         r"int64 in the template"):
        R.load_checkpoint(path, like)


def test_mismatch_number_of_leaves(saved):
    path, state = saved
    like = {**state, "extra": jnp.zeros(())}
    with pytest.raises(ValueError, match="the checkpoint has 2 leaves, the template 3"):
        R.load_checkpoint(path, like)


def test_mismatch_structure(saved):
    path, state = saved
    like = {"y": state["x"], "n": state["n"]}  # same leaves, different key
    with pytest.raises(ValueError, match="the PyTree structure differs") as e:
        R.load_checkpoint(path, like)
    assert "without --resume" in str(e.value)
    with pytest.raises(ValueError, match="the PyTree structure differs"):
        R.load_checkpoint(path, [state["n"], state["x"]])


def test_expect_meta_mismatch(saved):
    path, state = saved
    with pytest.raises(ValueError, match="has iteration = 0, expected 5"):
        R.load_checkpoint(path, state, expect_meta={"iteration": 5})
    R.load_checkpoint(path, state, expect_meta={"iteration": np.int64(0)})


def test_unstorable_leaf_rejected(tmp_path):
    with pytest.raises(TypeError, match=r"leaf \['f'\] .*no pickling"):
        R.save_checkpoint(tmp_path / "c.npz", {"f": "a string"}, {})
    with pytest.raises(TypeError, match=r"leaf \['g'\]"):
        R.save_checkpoint(tmp_path / "c.npz", {"g": lambda x: x}, {})
    assert not (tmp_path / "c.npz").exists()
    assert os.listdir(tmp_path) == []


def test_atomic_write_survives_crash_in_replace(tmp_path, monkeypatch):
    path = tmp_path / "c.npz"
    old = {"x": jnp.arange(3.0)}
    R.save_checkpoint(path, old, {"iteration": 1})
    before = path.read_bytes()

    def boom(src, dst):
        raise OSError("simulated crash during rename")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="simulated crash"):
        R.save_checkpoint(path, {"x": jnp.arange(3.0) + 100.0}, {"iteration": 2})
    monkeypatch.undo()

    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["c.npz"]  # no temporary file left behind
    restored, meta = R.load_checkpoint(path, old)
    assert meta == {"iteration": 1}
    assert np.array_equal(restored["x"], old["x"])


def test_loading_refuses_pickle(tmp_path, monkeypatch):
    good = tmp_path / "good.npz"
    state = {"x": jnp.arange(3.0)}
    R.save_checkpoint(good, state, {})
    # A forged archive: valid entries, but the leaf is an object array (needs pickle).
    with np.load(good, allow_pickle=False) as z:
        entries = {k: z[k] for k in z.files}
    entries["leaf_00000"] = np.array([1.0, "not a number", None], dtype=object)
    bad = tmp_path / "bad.npz"
    np.savez(bad, **entries)
    with pytest.raises(ValueError, match="'leaf_00000' could not be read without pickle"):
        R.load_checkpoint(bad, state)
    entries = {**entries, "leaf_00000": np.asarray(state["x"]),
               "__manifest__": np.array({"format": "ambujax-checkpoint"}, dtype=object)}
    np.savez(bad, **entries)
    with pytest.raises(ValueError, match="'__manifest__' could not be read without pickle"):
        R.load_checkpoint(bad, state)

    # and it is np.load(..., allow_pickle=False) that does the loading
    calls = []
    real_load = np.load

    def spy(*args, **kwargs):
        calls.append(kwargs)
        return real_load(*args, **kwargs)

    monkeypatch.setattr(np, "load", spy)
    R.load_checkpoint(good, state)
    assert calls and all(c.get("allow_pickle") is False for c in calls)


def test_not_a_checkpoint(tmp_path):
    p = tmp_path / "other.npz"
    np.savez(p, a=np.zeros(2))
    with pytest.raises(ValueError, match="not an ambujax checkpoint"):
        R.load_checkpoint(p, {"a": np.zeros(2)})
    with zipfile.ZipFile(p) as z:  # it is a plain zip of .npy files
        assert z.namelist() == ["a.npy"]


# ------------------------------------------------------------------------------------------------
# Checkpointer
# ------------------------------------------------------------------------------------------------


def test_checkpointer_rotation_latest_restore(tmp_path):
    ck = R.Checkpointer(tmp_path / "ck", every=5, keep=2)
    like = {"x": jnp.zeros(2), "i": jnp.asarray(0, jnp.int32)}
    assert ck.latest() is None
    assert ck.restore(like) is None
    saved = []
    for it in range(0, 23):
        state = {"x": jnp.full(2, float(it)), "i": jnp.asarray(it, jnp.int32)}
        p = ck.maybe_save(it, state, {"config_hash": "abc"})
        if it % 5 == 0:
            assert p == tmp_path / "ck" / f"ckpt_{it:06d}.npz"
            saved.append(it)
        else:
            assert p is None
        assert len(ck.checkpoints()) == min(len(saved), 2)
    assert sorted(os.listdir(tmp_path / "ck")) == ["ckpt_000015.npz", "ckpt_000020.npz"]
    assert ck.latest().name == "ckpt_000020.npz"
    state, meta = ck.restore(like)
    assert meta == {"config_hash": "abc", "iteration": 20}
    assert int(state["i"]) == 20 and state["i"].dtype == jnp.int32

    p = ck.maybe_save(22, {"x": jnp.full(2, 22.0), "i": jnp.asarray(22, jnp.int32)}, force=True)
    assert p.name == "ckpt_000022.npz"
    assert [q.name for q in ck.checkpoints()] == ["ckpt_000020.npz", "ckpt_000022.npz"]
    assert int(ck.restore(like)[0]["i"]) == 22


def test_checkpointer_never_deletes_newer_checkpoints(tmp_path):
    """Saving at a lower iteration (the current run's rotation) leaves checkpoints of higher
    iterations alone: a folder belongs to one run, and nothing of another run is deleted."""
    ck = R.Checkpointer(tmp_path, every=10, keep=2)
    for it in (10, 20, 30):
        ck.maybe_save(it, {"x": jnp.asarray(float(it))})
    assert [p.name for p in ck.checkpoints()] == ["ckpt_000020.npz", "ckpt_000030.npz"]
    newer = {p.name: p.read_bytes() for p in ck.checkpoints()}
    ck.maybe_save(0, {"x": jnp.asarray(-1.0)})
    assert [p.name for p in ck.checkpoints()] == ["ckpt_000000.npz", "ckpt_000020.npz",
                                                  "ckpt_000030.npz"]
    assert {n: (tmp_path / n).read_bytes() for n in newer} == newer


def test_checkpointer_arguments(tmp_path):
    with pytest.raises(ValueError, match="every"):
        R.Checkpointer(tmp_path, every=0)
    with pytest.raises(ValueError, match="keep"):
        R.Checkpointer(tmp_path, keep=0)
    ck = R.Checkpointer(tmp_path, every=1)
    with pytest.raises(ValueError, match="differs"):
        ck.maybe_save(3, {"x": jnp.zeros(())}, {"iteration": 4})
    (tmp_path / ".ckpt_000009.npz.abc.tmp").write_bytes(b"junk")  # a stray temp file
    (tmp_path / "notes.txt").write_text("x")
    assert ck.latest() is None


# ------------------------------------------------------------------------------------------------
# RunLog
# ------------------------------------------------------------------------------------------------


def test_runlog_round_trip(tmp_path):
    path = tmp_path / "sub" / "log.jsonl"
    log = R.RunLog(path)
    log.append({"iteration": 0, "loss": np.float64(1.25), "grad": jnp.array([1.0, 2.0]),
                "n": np.int32(3), "ok": np.bool_(True), "bad": float("nan"),
                "inf": jnp.asarray(jnp.inf), "vec": np.array([1.0, np.nan]), "t": (1, 2)})
    log.append({"iteration": 1, "loss": jnp.asarray(0.5, jnp.float32)})
    records = R.RunLog.read(path)
    assert records == [
        {"iteration": 0, "loss": 1.25, "grad": [1.0, 2.0], "n": 3, "ok": True, "bad": None,
         "inf": None, "vec": [1.0, None], "t": [1, 2]},
        {"iteration": 1, "loss": 0.5},
    ]
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert all(json.loads(line) for line in text.splitlines())  # strict JSON lines
    with pytest.raises(TypeError):
        log.append([1, 2])
    # reopening appends
    R.RunLog(path).append({"iteration": 2})
    assert [r["iteration"] for r in R.RunLog.read(path)] == [0, 1, 2]


def test_runlog_torn_last_line(tmp_path):
    path = tmp_path / "log.jsonl"
    log = R.RunLog(path)
    for i in range(3):
        log.append({"iteration": i, "loss": 1.0 / (i + 1)})
    with open(path, "ab") as f:  # a crash in the middle of writing a record
        f.write(b'{"iteration": 3, "loss": 0.2')
    assert [r["iteration"] for r in R.RunLog.read(path)] == [0, 1, 2]
    # a complete JSON object without its newline is also an unfinished write
    path2 = tmp_path / "log2.jsonl"
    path2.write_bytes(b'{"iteration": 0}\n{"iteration": 1}')
    assert R.RunLog.read(path2) == [{"iteration": 0}]
    # reopening cuts the torn line off, so the next record starts on its own line
    log = R.RunLog(path)
    log.append({"iteration": 3, "loss": 0.25})
    assert [r["iteration"] for r in R.RunLog.read(path)] == [0, 1, 2, 3]
    # damage elsewhere is reported, not skipped
    path3 = tmp_path / "log3.jsonl"
    path3.write_bytes(b'{"iteration": 0}\n{"iter\n{"iteration": 2}\n')
    with pytest.raises(ValueError, match="line 2"):
        R.RunLog.read(path3)


def test_runlog_history_replays_segments(tmp_path):
    """A resumed run appends a segment marker; history() drops the interrupted segment's records
    from the marker's start iteration on, and read() still returns every record ever written."""
    path = tmp_path / "log.jsonl"
    log = R.RunLog(path)
    assert log.segment_record(0)["run_segment"] == 0
    log.append(log.segment_record(0, checkpoint=None))
    for i in range(8):
        log.append({"iteration": i, "loss": float(i)})
    before = path.read_bytes()
    marker = log.segment_record(5, checkpoint="checkpoints/ckpt_000005.npz")
    assert marker["run_segment"] == 1 and marker["start_iteration"] == 5
    log.append(marker)
    for i in range(5, 10):
        log.append({"iteration": i, "loss": -float(i)})
    assert path.read_bytes().startswith(before)  # nothing before the resume is touched
    assert len(R.RunLog.read(path)) == 1 + 8 + 1 + 5
    hist = R.RunLog.history(path)
    assert [r["iteration"] for r in hist] == list(range(10))
    assert [r["loss"] for r in hist] == [0.0, 1.0, 2.0, 3.0, 4.0, -5.0, -6.0, -7.0, -8.0, -9.0]
    # A second resume, from further back, then a log written before markers existed.
    log.append(log.segment_record(2))
    log.append({"iteration": 2, "loss": 99.0})
    assert [r["loss"] for r in R.RunLog.history(path)] == [0.0, 1.0, 99.0]
    assert log.segment_record(0)["run_segment"] == 3
    legacy = tmp_path / "legacy.jsonl"
    legacy.write_text('{"iteration": 0}\n{"iteration": 1}\n')
    assert R.RunLog(legacy).segment_record(1)["run_segment"] == 1
    assert not hasattr(R.RunLog, "truncate_after")  # the log has no way to drop records


# ------------------------------------------------------------------------------------------------
# config_hash
# ------------------------------------------------------------------------------------------------


def test_config_hash():
    a = {"road": {"kind": "iso8608", "class": "C"}, "speed": 15.0, "gains": [1, 2]}
    b = {"gains": [1, 2], "speed": 15.0, "road": {"class": "C", "kind": "iso8608"}}
    h = R.config_hash(a)
    assert len(h) == 64 and all(c in "0123456789abcdef" for c in h)
    assert h == R.config_hash(b)
    assert h != R.config_hash({**a, "speed": 15.5})
    assert R.config_hash({"x": np.array([1.0, 2.0])}) == R.config_hash({"x": [1.0, 2.0]})
    # pinned: the hash must not change between versions (checkpoints refer to it)
    assert R.config_hash({"a": 1, "b": [1.5, None, "s"]}) == (
        "d57e49593eb712680f0ea63c2edc6d7bcd817fd4b43543c2d3eeee3619948afc"
    )
    with pytest.raises(TypeError):
        R.config_hash({"f": object()})


def test_runlog_append_flushes_and_fsyncs(tmp_path, monkeypatch):
    log = R.RunLog(tmp_path / "log.jsonl")
    synced = []
    real_fsync = os.fsync

    def spy(fd):
        synced.append(os.fstat(fd).st_size)
        return real_fsync(fd)

    monkeypatch.setattr(os, "fsync", spy)
    log.append({"iteration": 0})
    line_len = len(b'{"iteration": 0}\n')
    assert synced and synced[-1] == line_len  # the whole line had reached the file when synced


def test_atomic_writes_get_ordinary_file_permissions(tmp_path):
    """Results are meant to be shared: an atomically written file gets the mode an ordinary
    new file gets under the umask, not mkstemp's private 0600."""
    import os
    import stat

    from ambujax import io

    old = os.umask(0o022)
    try:
        path = io.atomic_write_text(tmp_path / "report.md", "# report\n")
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    assert path.read_text() == "# report\n"


# ----------------------------------------------------------------------------------------------
# The run-folder lock


def _hold_lock(folder):
    """A child process that takes the run lock of `folder` and waits; returns it once it holds
    the lock."""
    import subprocess
    import sys

    code = ("import sys, time\n"
            "from ambujax.io import recorder\n"
            f"recorder.RunLock({str(folder)!r}).acquire()\n"
            "print('locked', flush=True)\n"
            "time.sleep(120)\n")
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "locked"
    return child


def test_run_lock_refuses_a_second_writer_and_frees_a_killed_ones(tmp_path):
    import signal

    folder = tmp_path / "run"
    child = _hold_lock(folder)
    try:
        with pytest.raises(ValueError, match=rf"{folder} is in use by another ambujax run "
                                             rf"\(process {child.pid} on .*\); wait for it"):
            R.RunLock(folder).acquire()
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait()
    # The killed process's lock file stays, but the lock went with the process: stale.
    assert (folder / R.LOCK_NAME).is_file()
    with R.run_lock(folder):
        with R.run_lock(folder):  # re-entrant within one process
            pass
        assert str(folder.resolve()) in R.RunLock._held
    assert str(folder.resolve()) not in R.RunLock._held
    # The lock file is no evidence of a run, and moving a run aside leaves it.
    layout = R.RunLayout(kind="optimize", manifest="run.json", entries=("run.json",))
    assert R.run_evidence(folder, layout) == []


def _refused_while_locked(folder, capsys):
    """`ambujax optimize --out folder --resume` while a child process holds the folder's lock:
    (exit code, stderr lines, the child's pid)."""
    from ambujax import cli

    child = _hold_lock(folder)
    try:
        code = cli.main(["optimize", "--out", str(folder), "--resume"])
        return code, capsys.readouterr().err.strip().splitlines(), child.pid
    finally:
        child.kill()
        child.wait()


def test_two_optimize_runs_into_one_folder(tmp_path, capsys):
    """While one process runs in a folder, a second `ambujax optimize` into it (a resume
    included) is refused at once with one line, before anything is built."""
    from ambujax import cli

    folder = tmp_path / "opt"
    folder.mkdir()
    (folder / "log.jsonl").write_text('{"iteration": 0}\n')
    code, err, pid = _refused_while_locked(folder, capsys)
    # The log but no checkpoint: refused for that first (the cheap check), then for the lock.
    assert code == cli.EXIT_BAD_INPUT and len(err) == 1
    assert "nothing to resume from" in err[0] and "holds no checkpoint" in err[0]
    (folder / "checkpoints").mkdir()
    (folder / "checkpoints" / "ckpt_000000.npz").write_bytes(b"")
    code, err, pid = _refused_while_locked(folder, capsys)
    assert code == cli.EXIT_BAD_INPUT and len(err) == 1, err
    assert f"{folder} is in use by another ambujax run (process {pid}" in err[0]


def test_a_sweep_into_a_locked_folder_is_refused(tmp_path):
    import ambujax.analysis.sweep as SW

    folder = tmp_path / "chunks"
    child = _hold_lock(folder)
    try:
        with pytest.raises(ValueError, match=r"is in use by another ambujax run"):
            SW.sweep(SW.Case(controller="passive", duration=0.5), {"speed": [5.0, 6.0]},
                     checkpoint_dir=folder, progress=False)
    finally:
        child.kill()
        child.wait()
