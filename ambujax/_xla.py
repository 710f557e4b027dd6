"""The XLA compiler options of ambujax's compiled programs, defined once.

Every program ambujax compiles itself (a ride in `ambujax.simulate`, the design objective and
its gradient, the optimizer's step, a sweep's chunk, the benchmarks) is compiled by `jit`:
`equinox.filter_jit` with the options of `COMPILER_OPTIONS`. A caller who compiles a program of
their own around ambujax's functions (``jax.jit(lambda p: ambujax.simulate(p, ...))``) compiles
it with their own options, because an inner jit is inlined into the outer one; passing
``compiler_options=ambujax.compiler_options()`` to that `jax.jit` gives it the same options.

An option the installed XLA does not know (an older or a newer jaxlib) is left out, so the options
change speed only, never whether a program compiles: each is tried once per process on a
trivial program, at the first call of a function compiled by `jit`.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import numpy as np

COMPILER_OPTIONS = {"xla_cpu_use_fusion_emitters": False}
"""XLA options for ambujax's programs (names and values as in XLA's ``DebugOptions``).

``xla_cpu_use_fusion_emitters = False``: XLA:CPU emits its fused kernels with its elemental
LLVM emitter instead of the MLIR fusion emitters. Ambujax's loops are many small kernels (a
step matrix of a few dozen rows, the controller's nonlinear chain), and for them the elemental
kernels both compile and run faster on the CPU; the values agree to rounding. The measurements
are in `benchmarks/README.md` ("compiler options"). Only the CPU backend reads this option."""


def _unknown_option(error: Exception) -> bool:
    return "No such compile option" in str(error)


@functools.cache
def _known(name: str, value) -> bool:
    """Whether the installed XLA accepts compiler option `name` = `value` (tried once, on a
    trivial program of the default backend)."""
    try:
        jax.jit(lambda x: x + 1).lower(np.float32(0.0)).compile(compiler_options={name: value})
    except Exception as error:  # XLA's runtime error, whose class jaxlib versions name apart
        if _unknown_option(error):
            return False
        raise
    return True


def compiler_options(extra: dict | None = None) -> dict:
    """ambujax's compiler options (`COMPILER_OPTIONS`) that the installed XLA knows, with
    `extra` on top (an option of `extra` is passed as given: a misspelt one is an error).

    For a program a caller compiles around ambujax's functions:
    ``jax.jit(f, compiler_options=ambujax.compiler_options())``."""
    out = {k: v for k, v in COMPILER_OPTIONS.items() if _known(k, v)}
    out.update(extra or {})
    return out


try:
    from jax._src.core import trace_state_clean as _top_level
except ImportError:  # pragma: no cover - a JAX without it: no options rather than an error
    def _top_level() -> bool:
        return False


class _Jit:
    """`equinox.filter_jit` of a function, built at its first use so that the compiler options
    are resolved then (trying an option compiles a program, which an import should not do).

    JAX takes compiler options only on the outermost jit: called inside another trace (a jit, or
    a transformation, of the caller's or of ambujax's), the function is traced by the plain
    `equinox.filter_jit` and inlined, and the outer program's options apply."""

    def __init__(self, fun, extra, kwargs):
        functools.update_wrapper(self, fun)
        self._fun, self._extra, self._kwargs = fun, extra, kwargs
        self._jitted = None
        self._nested = eqx.filter_jit(fun, **kwargs)

    def _get(self):
        if self._jitted is None:
            self._jitted = eqx.filter_jit(
                self._fun, compiler_options=compiler_options(self._extra), **self._kwargs)
        return self._jitted

    def __call__(self, *args, **kwargs):
        return (self._get() if _top_level() else self._nested)(*args, **kwargs)

    def lower(self, *args, **kwargs):
        """`equinox.filter_jit`'s ahead-of-time lowering, with the same options."""
        return self._get().lower(*args, **kwargs)


def jit(fun=None, /, *, options: dict | None = None, **kwargs):
    """`equinox.filter_jit` of `fun` compiled with `compiler_options(options)`; usable as a
    decorator with or without arguments. `kwargs` go to `equinox.filter_jit`."""
    if fun is None:
        return functools.partial(jit, options=options, **kwargs)
    return _Jit(fun, options, kwargs)
