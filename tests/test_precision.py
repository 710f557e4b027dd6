"""Precision is the caller's choice: ``import ambujax`` changes no JAX setting, and
`ambujax.use_float64` is the one switch (tested in a fresh process: this one runs in float64,
`conftest.py`)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

_SCRIPT = textwrap.dedent("""
    import json
    import jax
    import ambujax as aj
    from ambujax import design as D

    out = {"x64_after_import": bool(jax.config.jax_enable_x64)}
    tr = aj.simulate(aj.Params(), aj.WattHump(), duration=0.2, dt=2e-3)
    out["default_dtype"] = str(tr.pelvis_acc.dtype)
    try:
        D.make_problem(duration=0.2, dt=2e-3)
        out["problem_error"] = None
    except ValueError as e:
        out["problem_error"] = str(e)
    aj.use_float64()
    leaves = jax.tree_util.tree_leaves(aj.Params())
    out["params_dtypes"] = sorted({str(x.dtype) for x in leaves})
    out["road_dtypes"] = sorted({str(x.dtype) for x in jax.tree_util.tree_leaves(aj.WattHump())})
    print(json.dumps(out))
""")


def test_import_changes_no_jax_setting_and_use_float64_switches():
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    env["PYTHONPATH"] = str(ROOT)
    proc = subprocess.run([sys.executable, "-c", _SCRIPT], env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["x64_after_import"] is False
    assert out["default_dtype"] == "float32"  # simulate follows JAX's default
    # The design problem refuses float32, before any compute, and names the fix.
    assert out["problem_error"] is not None and "ambujax.use_float64()" in out["problem_error"]
    # Every default parameter is made when Params() is called, not at import: all float64.
    assert out["params_dtypes"] == ["float64"] and out["road_dtypes"] == ["float64"]
