"""Kernels written once, run as plain Python or compiled by Numba when the compiled engine needs them.

A function marked :func:`kernel` is an ordinary Python function: importing its
module costs nothing and needs no Numba (the FMUs, ``import fdi``, the reference
engine).  :func:`compiled` gives its Numba twin: the same code object with the
kernels it calls replaced by their twins, so a compiled caller calls compiled
callees.  The arithmetic is the same code, so both run the same operations in
the same order.

Kernels must stay in Numba's nopython subset (scalars, arrays, ``math`` and
NumPy scalar functions, loops).
"""

import types

__all__ = ["kernel", "compiled"]

_TWINS = {}


def kernel(fn):
    """Mark ``fn`` as a kernel: plain Python here, compiled on demand by :func:`compiled`."""
    fn.__fdi_kernel__ = True
    return fn


def _global_names(code):
    names = set(code.co_names)
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            names |= _global_names(const)
    return names


def compiled(fn):
    """The Numba-compiled twin of the kernel ``fn`` (made once; its kernel callees compiled too)."""
    if not getattr(fn, "__fdi_kernel__", False):
        raise TypeError(f"{getattr(fn, '__qualname__', fn)!r} is not marked as a kernel (fdi._jit.kernel)")
    key = (fn.__module__, fn.__qualname__)
    twin = _TWINS.get(key)
    if twin is None:
        from numba import njit  # lazy: Numba (and LLVM) only for the compiled engine

        env = dict(fn.__globals__)
        for name in _global_names(fn.__code__):
            callee = env.get(name)
            if callee is not fn and getattr(callee, "__fdi_kernel__", False):
                env[name] = compiled(callee)
        py = types.FunctionType(fn.__code__, env, fn.__name__, fn.__defaults__, fn.__closure__)
        py.__module__, py.__qualname__, py.__doc__ = fn.__module__, fn.__qualname__, fn.__doc__
        twin = _TWINS[key] = njit(cache=True)(py)
    return twin
