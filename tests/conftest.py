"""Test configuration: float64 everywhere and strict rank promotion (diffrax/optax habit), and
a quicker XLA compile.

The tests' rides are short, so their time is mostly XLA compiling the CPU programs: the suite
compiles with LLVM's backend optimization level 0 (``--xla_backend_optimization_level=0``, added
to ``XLA_FLAGS`` unless it already sets one), which takes the suite's time down by about a third
and changes no test's verdict. ``AMBUJAX_TEST_XLA_OPTIMIZE=1`` runs the suite with XLA's default
optimization, as the package runs elsewhere (the studies and the benchmarks always do).
"""
import os

if os.environ.get("AMBUJAX_TEST_XLA_OPTIMIZE", "0") != "1" and \
        "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + " --xla_backend_optimization_level=0").strip()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")


import pytest  # noqa: E402


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop JAX's compiled programs after every test module. The suite compiles a few hundred
    XLA programs; keeping all of them alive in one process can exhaust the process's memory
    mappings, which aborts the XLA CPU compiler."""
    yield
    jax.clear_caches()
