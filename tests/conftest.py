"""Test configuration: float64 everywhere and strict rank promotion (diffrax/optax habit)."""
import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
