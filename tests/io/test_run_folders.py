"""Runs are never lost: the run-folder rules of `optimize` and `sweep` (Python and CLI).

A folder holds one run. A new run into a folder that holds one is refused unless it resumes or
says --overwrite (which moves the earlier run into ``previous-<UTC time>/``, byte for byte);
--resume with nothing to resume from is an error; a damaged latest checkpoint falls back to the
previous good one with a warning; the log keeps every line it ever had.

Optimizations use the tiny analytic problem of test_optimize.py (milliseconds an iteration); the
sweeps one cheap structure (passive, step road, 0.2 s at 200 Hz, chunks of one point), compiled
once for the whole module.
"""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import jax
import numpy as np
import pytest

from ambujax import cli
from ambujax.cli import optimize as cli_optimize
from ambujax.analysis import optimize as O
from ambujax.report import optimize as report_optimize
from ambujax.io import recorder as R
from ambujax.analysis import sweep as SW
from analytic_problem import analytic as _analytic

ROOT = Path(__file__).resolve().parents[2]
SETTINGS = O.ALSettings(method="adam", learning_rate=0.05, inner=5)


def _snapshot(folder: Path) -> dict:
    """Every record under `folder` (relative path -> bytes): every file but the run lock
    (`recorder.LOCK_NAME`, which says who writes the folder now, not what a run wrote)."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.name != R.LOCK_NAME}


def _run(out, max_iter, **kw):
    return O.optimize(_analytic(), max_iter=max_iter, settings=kw.pop("settings", SETTINGS),
                      out=out, checkpoint_every=7, **kw)


def _same_state(a, b):
    la, lb = jax.tree_util.tree_leaves(a.state), jax.tree_util.tree_leaves(b.state)
    return len(la) == len(lb) and all(np.asarray(x).tobytes() == np.asarray(y).tobytes()
                                      for x, y in zip(la, lb))


@pytest.fixture(scope="module")
def straight():
    """The uninterrupted 40-iteration run, the reference of every resume."""
    return _run(None, 40)


# ------------------------------------------------------------------------------------------------
# optimize: which folders a new run may use
# ------------------------------------------------------------------------------------------------


def test_new_optimization_into_a_run_folder_refuses_and_touches_nothing(tmp_path):
    out = tmp_path / "opt"
    _run(out, 10)
    assert (out / "run.json").is_file()
    assert json.loads((out / "run.json").read_text())["config_hash"] == O.run_fingerprint(SETTINGS)
    before = _snapshot(out)
    with pytest.raises(ValueError) as e:
        _run(out, 10)
    msg = str(e.value)
    assert str(out) in msg and "already holds an earlier optimization run" in msg
    assert "--resume" in msg and "--overwrite" in msg and "overwrite=True" in msg
    assert f"same configuration ({O.run_fingerprint(SETTINGS)[:12]})" in msg
    other = O.ALSettings(method="adam", learning_rate=0.05, inner=6)
    mine, theirs = O.run_fingerprint(SETTINGS)[:12], O.run_fingerprint(other)[:12]
    with pytest.raises(ValueError,
                       match=f"another configuration \\({mine}; this run's is {theirs}"):
        _run(out, 10, settings=other)
    assert _snapshot(out) == before  # a refusal changes nothing


@pytest.mark.parametrize("leftover", ["run.json", "log.jsonl", "checkpoint", "design.json"])
def test_any_sign_of_a_run_makes_a_folder_taken(tmp_path, leftover):
    """A killed run can leave any one of these behind; each one alone is enough to refuse."""
    out = tmp_path / "opt"
    _run(out, 8)
    keep = {"run.json": "run.json", "log.jsonl": "log.jsonl", "design.json": "design.json",
            "checkpoint": "checkpoints/ckpt_000008.npz"}[leftover]
    (out / "design.json").write_text("{}")
    for p in sorted(out.rglob("*"), reverse=True):
        if p.is_file() and str(p.relative_to(out)) != keep:
            p.unlink()
    with pytest.raises(ValueError, match="already holds an earlier optimization run"):
        _run(out, 8)


def test_empty_leftovers_do_not_make_a_run(tmp_path):
    out = tmp_path / "opt"
    (out / "checkpoints").mkdir(parents=True)
    (out / "log.jsonl").write_bytes(b"")
    (out / "notes.txt").write_text("mine")  # not a file of a run
    res = _run(out, 3)
    assert [r["iteration"] for r in res.history] == [0, 1, 2]
    assert (out / "notes.txt").read_text() == "mine"


def test_overwrite_moves_the_earlier_run_aside_byte_identical(tmp_path):
    out = tmp_path / "opt"
    _run(out, 10)
    (out / "design.json").write_text('{"result": 1}\n')  # as write_results leaves it
    (out / "notes.txt").write_text("not the run's")
    before = _snapshot(out)
    with pytest.warns(R.RunFolderWarning, match="moved the earlier optimization run"):
        res = _run(out, 4, overwrite=True)
    moved = sorted(out.glob("previous-*"))
    assert len(moved) == 1 and moved[0].name.startswith("previous-2")  # a UTC time stamp
    old = {k: v for k, v in before.items() if k != "notes.txt"}
    assert _snapshot(moved[0]) == old  # every file of the earlier run, byte for byte
    assert (out / "notes.txt").read_text() == "not the run's"  # other files stay put
    assert [r["iteration"] for r in R.RunLog.history(out / "log.jsonl")] == [0, 1, 2, 3]
    assert [r["iteration"] for r in res.history] == [0, 1, 2, 3]
    # A second overwrite gets its own folder; the first one is left alone.
    with pytest.warns(R.RunFolderWarning):
        _run(out, 2, overwrite=True)
    assert len(list(out.glob("previous-*"))) == 2
    assert _snapshot(moved[0]) == old
    with pytest.raises(ValueError, match="exclude each other"):
        _run(out, 2, overwrite=True, resume=True)


def test_resume_with_nothing_to_resume_from_is_an_error(tmp_path):
    missing = tmp_path / "never-ran"
    with pytest.raises(ValueError, match=f"nothing to resume from: {missing} holds no"):
        _run(missing, 5, resume=True)
    assert not missing.exists()
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ValueError, match=f"nothing to resume from: {empty}"):
        _run(empty, 5, resume=True)
    assert os.listdir(empty) == []
    # A run stopped before it wrote any checkpoint (here: they were removed).
    out = tmp_path / "opt"
    _run(out, 5)
    for p in (out / "checkpoints").iterdir():
        p.unlink()
    log = (out / "log.jsonl").read_bytes()
    with pytest.raises(ValueError, match="nothing to resume from: .*holds no checkpoint.*"
                                         "--overwrite"):
        _run(out, 8, resume=True)
    assert (out / "log.jsonl").read_bytes() == log
    with pytest.raises(ValueError, match="resume=True needs out="):
        _run(None, 5, resume=True)


# ------------------------------------------------------------------------------------------------
# optimize: damaged checkpoints, the log across a resume
# ------------------------------------------------------------------------------------------------


def _damage(path: Path, how: str) -> bytes:
    data = path.read_bytes()
    if how == "empty":
        bad = b""
    elif how == "half":
        bad = data[: len(data) // 2]
    elif how == "garbage":
        bad = np.random.default_rng(0).bytes(len(data))
    elif how == "bitflip":  # the zip's structure intact, one member's bytes (and CRC) not
        i = data.index(b"__meta__.npy") + 80  # inside that member's bytes
        bad = data[:i] + bytes([data[i] ^ 0xFF]) + data[i + 1:]
    else:  # "wrong entries": a valid NPZ archive that is not a complete checkpoint
        with np.load(path, allow_pickle=False) as z:
            kept = {k: z[k] for k in z.files if k not in ("__meta__", "leaf_00003")}
        import io

        buf = io.BytesIO()
        np.savez(buf, **kept)
        bad = buf.getvalue()
    path.write_bytes(bad)
    return bad


@pytest.mark.parametrize("how", ["empty", "half", "garbage", "bitflip", "wrong entries"])
def test_damaged_latest_checkpoint_falls_back_to_the_previous_good_one(tmp_path, straight, how):
    out = tmp_path / "opt"
    _run(out, 23)  # "killed" after 23 iterations: checkpoints 21 and 23 are kept
    ckpts = sorted(p.name for p in (out / "checkpoints").iterdir())
    assert ckpts == ["ckpt_000021.npz", "ckpt_000023.npz"]
    bad = _damage(out / "checkpoints" / "ckpt_000023.npz", how)
    log_before = (out / "log.jsonl").read_bytes()
    with pytest.warns(R.RunFolderWarning, match=r"ckpt_000023\.npz is damaged .*falling back to "
                                                r"ckpt_000021\.npz"):
        resumed = _run(out, 40, resume=True)
    assert _same_state(resumed, straight)  # bit for bit the uninterrupted result
    log_after = (out / "log.jsonl").read_bytes()
    assert log_after.startswith(log_before)  # every line the log had is still there
    raw = R.RunLog.read(out / "log.jsonl")
    assert [r["iteration"] for r in raw if "iteration" in r] == (list(range(23))
                                                                 + list(range(21, 40)))
    marker = [r for r in raw if "run_segment" in r][-1]
    assert marker["start_iteration"] == 21
    assert marker["checkpoint"] == "checkpoints/ckpt_000021.npz"
    assert [r["iteration"] for r in resumed.history] == list(range(40))
    assert ([r["objective"] for r in resumed.history]
            == [r["objective"] for r in straight.history])
    # The damaged file is set aside, not deleted, and no longer taken for a checkpoint.
    aside = list((out / "checkpoints").glob("ckpt_000023.npz.damaged-*"))
    assert len(aside) == 1 and aside[0].read_bytes() == bad


def test_no_readable_checkpoint_is_a_clear_error(tmp_path):
    out = tmp_path / "opt"
    _run(out, 23)
    _damage(out / "checkpoints" / "ckpt_000023.npz", "half")
    _damage(out / "checkpoints" / "ckpt_000021.npz", "empty")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(ValueError, match=r"No checkpoint in .*checkpoints can be read "
                                             r"\(ckpt_000023\.npz, ckpt_000021\.npz") as e:
            _run(out, 40, resume=True)
    assert type(e.value) is ValueError and e.value.__context__ is None  # no zip traceback
    assert "--overwrite" in str(e.value)
    assert len([w for w in caught if issubclass(w.category, R.RunFolderWarning)]) == 2
    # and what a damaged archive raises underneath is always a CheckpointDamaged ValueError
    for how in ("empty", "half", "garbage"):
        p = tmp_path / f"{how}.npz"
        R.save_checkpoint(p, {"x": np.arange(3.0)})
        _damage(p, how)
        with pytest.raises(R.CheckpointDamaged):
            R.load_checkpoint(p, {"x": np.arange(3.0)})


def test_kill_9_during_a_run_then_resume(tmp_path, straight):
    """A real SIGKILL: a subprocess optimizes (slowed to ~5 ms an iteration), is killed once a
    few checkpoints exist, and the run is resumed here; the log keeps every complete line the
    killed process wrote, and the result is the uninterrupted one, bit for bit."""
    out = tmp_path / "opt"
    script = tmp_path / "run.py"
    script.write_text(textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {str(ROOT / "tests")!r})
        import conftest  # float64, as in this process
        from ambujax.analysis import optimize as O
        from analytic_problem import analytic as _analytic
        O.optimize(_analytic(), max_iter=10**6, out={str(out)!r}, checkpoint_every=7,
                   settings=O.ALSettings(method="adam", learning_rate=0.05, inner=5),
                   progress=lambda rec: time.sleep(0.005))
    """))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, str(script)], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while not (out / "checkpoints" / "ckpt_000014.npz").exists():
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "no checkpoint appeared"
            time.sleep(0.01)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    log_before = (out / "log.jsonl").read_bytes()
    killed_at = len(R.RunLog.read(out / "log.jsonl")) - 1
    assert 14 <= killed_at < 40
    resumed = _run(out, 40, resume=True)
    assert _same_state(resumed, straight)
    kept = log_before[: log_before.rfind(b"\n") + 1]  # (a torn last line is not a record)
    assert (out / "log.jsonl").read_bytes().startswith(kept)
    assert [r["iteration"] for r in R.RunLog.history(out / "log.jsonl")] == list(range(40))
    with pytest.raises(ValueError, match="already holds"):  # and it is still one run's folder
        _run(out, 40)


# ------------------------------------------------------------------------------------------------
# optimize: the command line
# ------------------------------------------------------------------------------------------------


@pytest.fixture
def tiny_cli(monkeypatch, tmp_path):
    """`ambujax optimize` on the analytic problem (the folder logic is the CLI's own; building
    and writing the real problem is tested in cli/test_cli.py)."""
    def problem_from_config(cfg):
        return _analytic(), O.settings_from_config(cfg), {
            "max_iter": 12, "checkpoint_every": 4, "scenarios": [], "names": [], "starts": None}

    def write_results(problem, result, out, names, before=None, robustness=None):
        summary = {"iterations": int(result.state.iteration),
                   "history": [r["iteration"] for r in result.history]}
        from ambujax import io

        io.write_json(Path(out) / "design.json", summary)
        return summary

    monkeypatch.setattr(O, "problem_from_config", problem_from_config)
    monkeypatch.setattr(report_optimize, "write_results", write_results)
    monkeypatch.setattr(cli_optimize, "_robustness", lambda problem, z: None)
    cfg = tmp_path / "d.toml"
    cfg.write_text("[optimize]\ninner = 5\nlearning_rate = 0.05\nmax_iter = 12\n")
    return cfg


def _cli(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_cli_optimize_folder_rules(tiny_cli, tmp_path, capsys):
    out = tmp_path / "opt"
    base = ["optimize", "--config", tiny_cli, "--out", out, "--json"]
    code, text, _ = _cli(capsys, *base)
    assert code == 0 and json.loads(text)["iterations"] == 12
    before = _snapshot(out)
    code, _, err = _cli(capsys, *base)  # a new run into the folder: refused
    assert code == 2 and "already holds an earlier optimization run" in err
    assert "--resume" in err and "--overwrite" in err and "Traceback" not in err
    assert _snapshot(out) == before
    code, _, err = _cli(capsys, *base, "--resume", "--max-iter", "0")  # nothing lost either
    assert code == 0
    code, _, err = _cli(capsys, "optimize", "--config", tiny_cli, "--out", tmp_path / "none",
                        "--resume")
    assert code == 2 and f"nothing to resume from: {tmp_path / 'none'}" in err
    with pytest.raises(SystemExit):  # argparse: not allowed together
        cli.main(["optimize", "--out", str(out), "--resume", "--overwrite"])
    assert "not allowed with argument" in capsys.readouterr().err
    # A damaged latest checkpoint: the warning is one line on stderr, and the run goes on.
    latest = sorted((out / "checkpoints").glob("ckpt_*.npz"))[-1]
    assert latest.name == "ckpt_000012.npz"
    _damage(latest, "half")
    code, text, err = _cli(capsys, *base, "--resume", "--max-iter", "16")
    assert code == 0 and json.loads(text)["history"] == list(range(16))
    assert (f"ambujax optimize: warning: {latest} is damaged" in err
            and "falling back to ckpt_000008.npz" in err)
    # --overwrite: the earlier run moves aside, byte for byte, and a new one starts.
    before = _snapshot(out)
    code, text, err = _cli(capsys, *base, "--overwrite", "--max-iter", "3")
    assert code == 0 and json.loads(text)["history"] == [0, 1, 2]
    assert "ambujax optimize: warning: moved the earlier optimization run" in err
    (moved,) = out.glob("previous-*")
    assert _snapshot(moved) == before


# ------------------------------------------------------------------------------------------------
# sweep: Python and the command line
# ------------------------------------------------------------------------------------------------

CASE = SW.Case(road="step", controller="passive", duration=0.2, dt=5e-3)
DAMPINGS = [50.0, 500.0, 2000.0]


def _sweep(folder, values=DAMPINGS, **kw):
    return SW.sweep(CASE, {"air_spring.damping": list(values)}, chunk_size=1, progress=False,
                    checkpoint_dir=folder, **kw)


def _equal(a, b):
    return all(np.array_equal(a[k].values, b[k].values) for k in SW.sweep_outputs())


def test_sweep_folder_rules(tmp_path):
    folder = tmp_path / "ck"
    first = _sweep(folder)
    assert first.attrs["chunks_computed"] == 3
    man = json.loads((folder / "sweep.json").read_text())
    assert man["config_hash"] == man["sweep_hash"] == first.attrs["sweep_hash"]
    again = _sweep(folder)  # the same sweep resumes, implicitly
    assert again.attrs["chunks_loaded"] == 3 and again.attrs["chunks_computed"] == 0
    before = _snapshot(folder)
    other = [60.0, 500.0, 2000.0]
    with pytest.raises(ValueError) as e:
        _sweep(folder, other)
    msg = str(e.value)
    assert "already holds an earlier sweep run" in msg
    assert first.attrs["sweep_hash"][:12] in msg
    assert "another configuration" in msg and "overwrite=True" in msg and "--overwrite" in msg
    assert _snapshot(folder) == before
    with pytest.warns(R.RunFolderWarning, match="moved the earlier sweep run"):
        new = _sweep(folder, other, overwrite=True)
    assert new.attrs["chunks_computed"] == 3
    (moved,) = folder.glob("previous-*")
    assert _snapshot(moved) == before
    # Chunks without their manifest: whose they are is unknown, so a sweep is refused too.
    (folder / "sweep.json").unlink()
    with pytest.raises(ValueError, match="no sweep.json, so whose run it is is unknown"):
        _sweep(folder, other)


@pytest.mark.parametrize("how", ["empty", "half", "garbage", "wrong entries"])
def test_damaged_sweep_chunk_is_computed_again(tmp_path, how):
    folder = tmp_path / "ck"
    full = _sweep(folder)
    chunk = folder / "chunk_000001.npz"
    bad = _damage(chunk, how)
    with pytest.warns(R.RunFolderWarning, match=r"chunk_000001\.npz is damaged .*computing the "
                                                r"chunk again"):
        again = _sweep(folder)
    assert again.attrs["chunks_loaded"] == 2 and again.attrs["chunks_computed"] == 1
    assert _equal(again, full)
    (aside,) = folder.glob("chunk_000001.npz.damaged-*")
    assert aside.read_bytes() == bad
    assert _sweep(folder).attrs["chunks_loaded"] == 3  # the recomputed chunk is whole again


def _sweep_config(tmp_path, name, values):
    path = tmp_path / name
    path.write_text(textwrap.dedent(f"""
        [sweep]
        road = "step"
        controller = "passive"
        duration = 0.2
        dt = 5e-3
        chunk_size = 1
        [[sweep.axis]]
        name = "air_spring.damping"
        values = {list(values)}
    """))
    return path


def test_cli_sweep_folder_rules(tmp_path, capsys):
    out = tmp_path / "out"
    a = _sweep_config(tmp_path, "a.toml", DAMPINGS)
    b = _sweep_config(tmp_path, "b.toml", [60.0, 500.0])
    base = ["sweep", "--out", out, "--json", "--no-progress"]
    code, text, _ = _cli(capsys, *base, "--config", a)
    assert code == 0 and json.loads(text)["chunks_loaded"] == 0
    code, text, _ = _cli(capsys, *base, "--config", a)  # the same config resumes
    assert code == 0 and json.loads(text)["chunks_loaded"] == 3
    before = _snapshot(out)
    code, _, err = _cli(capsys, *base, "--config", b)  # another sweep: refused
    assert code == 2 and "already holds an earlier sweep run" in err and "--overwrite" in err
    assert _snapshot(out) == before
    code, text, err = _cli(capsys, *base, "--config", b, "--overwrite")
    assert code == 0 and json.loads(text)["n_points"] == 2
    assert "ambujax sweep: warning: moved the earlier sweep run" in err
    (moved,) = out.glob("previous-*")
    assert _snapshot(moved) == before  # sweep.nc, sweep.csv and checkpoints/, byte for byte
    assert {"sweep.nc", "sweep.csv", "checkpoints"} <= {p.name for p in moved.iterdir()}
    # Results whose checkpoints are gone: whose they are is unknown, so refused too.
    for p in (out / "checkpoints").iterdir():
        p.unlink()
    code, _, err = _cli(capsys, *base, "--config", a)
    assert code == 2 and "whose run it is is unknown" in err and "sweep.nc" in err


@pytest.mark.slow
def test_kill_9_of_the_cli_then_resume(tmp_path, capsys):
    """`python -m ambujax.cli optimize` on a small real problem, killed with SIGKILL once its
    second checkpoint exists, then resumed with --resume: the log keeps every complete line, and
    the design equals that of an uninterrupted run of the same length."""
    cfg = tmp_path / "d.toml"
    cfg.write_text('[optimize]\nmax_iter = 50\nduration = 1.5\ncheckpoint_every = 1\n'
                   '[[scenario]]\nroad = "step"\nspeed_kmh = 20\n')
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "ambujax.cli", "optimize", "--config",
                             str(cfg), "--out", str(out)], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 500
        while not (out / "checkpoints" / "ckpt_000002.npz").exists():
            assert proc.poll() is None, "the run ended before it was killed"
            assert time.monotonic() < deadline, "no checkpoint appeared"
            time.sleep(0.01)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    log_before = (out / "log.jsonl").read_bytes()
    kept = log_before[: log_before.rfind(b"\n") + 1]
    n = 8
    assert len([r for r in R.RunLog.read(out / "log.jsonl") if "iteration" in r]) < n
    code, text, _ = _cli(capsys, "optimize", "--config", cfg, "--out", out, "--resume",
                         "--max-iter", n, "--json")
    assert code == 0
    resumed = json.loads(text)
    assert (out / "log.jsonl").read_bytes().startswith(kept)
    assert [r["iteration"] for r in R.RunLog.history(out / "log.jsonl")] == list(range(n))
    code, text, _ = _cli(capsys, "optimize", "--config", cfg, "--out", tmp_path / "straight",
                         "--max-iter", n, "--json")
    assert code == 0
    straight = json.loads(text)
    assert resumed["design"] == straight["design"]
    assert resumed["objective"] == straight["objective"]
