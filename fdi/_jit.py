"""Kernels written once, run as plain Python or compiled by Numba when the compiled engine needs them.

A function marked :func:`kernel` is an ordinary Python function: importing its
module costs nothing and needs no Numba (the FMUs, ``import fdi``, the reference
engine).  :func:`compiled` gives its Numba twin: the same code object with the
kernels it calls replaced by their twins, so a compiled caller calls compiled
callees.  The arithmetic is the same code, so both run the same operations in
the same order.

Kernels must stay in Numba's nopython subset (scalars, arrays, ``math`` and
NumPy scalar functions, loops).

The twins are cached on disk in ``cache_dir("numba")`` (``~/.cache/fdi/numba``), in a folder named by a digest
of the source files of the kernel *and every kernel it calls*, and nothing else: a fresh checkout, another
virtual environment or a read-only install find what an identical source compiled before (Numba's own cache
lives beside each source file, keyed by its path), and a change to a callee's file compiles its callers again
(Numba's own cache checks only the caller's file, and would run the old callee compiled into it).  Where that
folder cannot be written, Numba's own cache is used.
"""

import hashlib
import inspect
import types

from ._cache import cache_dir

__all__ = ["kernel", "compiled", "njit_cached", "source_digest"]

_TWINS = {}
_FILES = {}  # (module, qualname) -> the source files a twin's machine code depends on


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
        env = dict(fn.__globals__)
        for name in _global_names(fn.__code__):
            callee = env.get(name)
            if callee is not fn and getattr(callee, "__fdi_kernel__", False):
                env[name] = compiled(callee)
        py = types.FunctionType(fn.__code__, env, fn.__name__, fn.__defaults__, fn.__closure__)
        py.__module__, py.__qualname__, py.__doc__ = fn.__module__, fn.__qualname__, fn.__doc__
        twin = _TWINS[key] = njit_cached(py)
    return twin


def njit_cached(fn=None, **options):
    """``numba.njit(**options)`` with the disk cache of this module (a decorator, with or without options): for
    compiled functions that are not kernels (the engine's loop), so that they too are compiled again when a kernel
    they call changes."""
    if fn is None:
        return lambda f: njit_cached(f, **options)
    from numba import njit  # lazy: Numba (and LLVM) only for the compiled engine
    from numba.core import caching  # lazy: as above

    files = {inspect.getsourcefile(fn)}
    for name in _global_names(fn.__code__):
        dep = getattr(fn.__globals__.get(name), "py_func", None)   # a Numba dispatcher it calls
        if dep is not None:
            files |= _FILES.get((dep.__module__, dep.__qualname__), set())
    _FILES[(fn.__module__, fn.__qualname__)] = files
    twin = njit(**options)(fn)
    cache = _disk_cache(fn, files, caching)
    if cache is None:
        twin.enable_caching()
    else:
        twin._cache = cache
    return twin


def source_digest(files):
    """The digest that names a twin's cache folder: SHA-256 over the contents of ``files`` (in sorted order)."""
    h = hashlib.sha256()
    for path in sorted(files):
        with open(path, "rb") as f:
            data = f.read()
        h.update(len(data).to_bytes(8, "little") + data)
    return h.hexdigest()


def _disk_cache(py, files, caching):
    """A Numba function cache for ``py`` in ``cache_dir("numba")/<digest of files>``, or None (Numba's internals
    not as known, or the folder not writable: Numba's own cache then); ``caching`` is ``numba.core.caching``."""
    try:
        CompileResultCacheImpl, FunctionCache = caching.CompileResultCacheImpl, caching.FunctionCache
        _CacheLocator = caching._CacheLocator
    except AttributeError:
        return None
    digest = source_digest(files)
    path = str(cache_dir("numba") / digest[:24])

    class Locator(_CacheLocator):
        def __init__(self, py_func, py_file):
            self._lineno = py_func.__code__.co_firstlineno

        def get_cache_path(self):
            return path

        def get_source_stamp(self):
            return digest

        def get_disambiguator(self):
            return str(self._lineno)

        @classmethod
        def from_function(cls, py_func, py_file):
            self = cls(py_func, py_file)
            try:
                self.ensure_cache_path()
            except OSError:
                return None
            return self

    class Impl(CompileResultCacheImpl):
        _locator_classes = [Locator, *CompileResultCacheImpl._locator_classes]

    class Cache(FunctionCache):
        _impl_class = Impl

    try:
        return Cache(py)
    except Exception:  # noqa: BLE001 -- any surprise in Numba's internals: its own cache instead
        return None
