"""Test configuration: float64 everywhere and strict rank promotion (diffrax/optax habit)."""
import jax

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
