"""Small array operations whose reverse-mode rule is written for the simulator's inner loop.

On XLA:CPU the loop's time is set by the number of operations per sample, not by their size
(each costs 50–100 ns however small). JAX transposes every slice of a vector into a zero-padded
copy, and the copies of the pieces of one vector are then added: for a vector cut into k pieces
the backward pass runs 2k − 1 operations where one concatenation would do. `split` cuts a vector
into pieces with a rule that joins the pieces' cotangents in one concatenation.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np


@functools.partial(jax.custom_vjp, nondiff_argnums=(1, 2))
def split(x, sizes: tuple, axis: int = 0):
    """Cut `x` along `axis` into consecutive pieces of the given `sizes` (which must add up to
    ``x.shape[axis]``); returns a tuple. Differentiable (reverse mode: the pieces' cotangents are
    concatenated; forward mode is not available)."""
    edges = np.cumsum((0,) + tuple(sizes))
    if edges[-1] != x.shape[axis]:
        raise ValueError(f"split sizes {sizes} add up to {edges[-1]}, but the axis has "
                         f"{x.shape[axis]} entries.")
    return tuple(jax.lax.slice_in_dim(x, int(a), int(b), axis=axis)
                 for a, b in zip(edges[:-1], edges[1:]))


def _split_fwd(x, sizes, axis):
    return split(x, sizes, axis), None


def _split_bwd(sizes, axis, _, g):
    return (jnp.concatenate(g, axis=axis),)


split.defvjp(_split_fwd, _split_bwd)
