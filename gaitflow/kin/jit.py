"""Compiled kernels, declared without importing numba: ``@kernel``, ``@intrinsic``.

Plugins (and :mod:`gaitflow.kin.quat`, :mod:`gaitflow.kin.anatomy`) declare their numba
kernels with :func:`kernel` instead of ``numba.njit``::

    from gaitflow.kin.jit import kernel

    @kernel("(f8[:, ::1], f8, f8[:, ::1])", cost=0.5, error_model="numpy")
    def smooth_block(x, alpha, out):  # compiled with numba, cache=True
        ...

    @kernel()                         # a helper for other kernels: no signature
    def _step(a, b):
        ...

Importing a module of kernels neither imports numba nor compiles anything, so the commands
that do not compute start fast.

* ``@kernel(*signatures, cost=..., strict=False, **options)`` returns a :class:`Kernel`: a
  callable stand-in that creates the numba dispatcher (``numba.njit(cache=True, **options)``)
  the first time it is called, used inside another kernel, or compiled.  ``signatures`` are
  numba argument-type strings (``"(f8[:, ::1], i8)"``): the types the callers pass, which a
  run compiles ahead of its first block.  Without signatures the kernel compiles on first
  use for the types it is called with (numba's default): right for helpers called only from
  other kernels.  ``strict=True`` makes the declared signatures the only ones (callers'
  types are converted to them, e.g. a constant ``0`` to ``int64``), so a helper called from
  several kernels is compiled once instead of once per literal or layout.  ``cost`` is the
  compile time in seconds on a 2-core machine (the compile notice's estimate, the progress
  bar's weights, the balance of parallel compile workers).
* A stage, source or sink lists its kernels in the class attribute ``kernels`` (kernels, or
  ``"module:qualname"`` / ``"module"`` strings); :func:`kernels_of` collects them.  Before a
  run the engine calls the ``gaitflow_prepare_run`` hook with the graph's components: the
  ``gaitflow_jit`` plugin compiles what is not cached yet, in parallel, with a notice and a
  progress bar, and sets where the cache lives.  Without such a plugin every kernel compiles
  in the calling process on its first use (numba's own cache location rules).
* An orchestrating plugin plugs in through :func:`set_backend` (core never imports it).

Inside kernels, other kernels are referred to as usual (module globals or ``mod.name``): the
first compilation replaces the stand-ins of undeclared helpers in the module's globals by
their dispatchers, and numba sees a declared kernel's stand-in as its dispatcher.
"""
from __future__ import annotations

__all__ = ["Kernel", "kernel", "intrinsic", "kernels_of", "all_kernels", "kernels_in",
           "Backend", "set_backend"]

import errno
import importlib
import os
import sys
import threading
from typing import Any, Callable, Iterable, Sequence

_ALL: dict[str, "Kernel"] = {}        # "module:qualname" -> Kernel, every declared kernel
_MATERIALISED: set[str] = set()       # modules whose stand-ins are replaced by dispatchers
_LOCK = threading.RLock()
DEFAULT_COST = 0.3
"""Compile seconds assumed for a kernel that declares no ``cost``."""


class Backend:
    """How kernels are compiled and where they are cached: this default compiles in the
    calling process and leaves the cache location to numba.  A plugin (``gaitflow_jit``)
    installs a subclass with :func:`set_backend`."""

    def compile(self, kernels: list["Kernel"], label: str) -> None:
        """Compile (or load) the declared signatures of ``kernels`` (a kernel's first call)."""
        for k in kernels:
            k._compile_declared()

    def cache_dir(self, func: Callable[..., Any]) -> str | None:
        """numba's ``CACHE_DIR`` for the dispatcher of ``func`` ("" beside the source), or
        None for numba's default."""
        return None

    def numba_loaded(self) -> None:
        """Called once, when the first kernel module is materialised (numba is imported)."""


_BACKEND: Backend = Backend()


def set_backend(backend: Backend) -> None:
    """Use ``backend`` for every kernel from now on (dispatchers made already keep their
    cache location)."""
    global _BACKEND
    _BACKEND = backend


class Kernel:
    """A numba kernel declared with :func:`kernel`: call it like the function.

    ``py_func`` is the Python function, ``signatures`` the declared argument types,
    ``dispatcher`` the numba dispatcher (created, not compiled, on first access)."""

    def __init__(self, func: Callable[..., Any], signatures: Sequence[str], options: dict,
                 cost: float | None, strict: bool, kind: str = "njit") -> None:
        self.py_func = func
        self.__name__ = func.__name__
        self.__qualname__ = func.__qualname__
        self.__module__ = func.__module__
        self.__doc__ = func.__doc__
        self.__wrapped__ = func
        self.signatures = tuple(signatures)
        self.options = dict(options)
        self.cost = float(cost if cost is not None else DEFAULT_COST)
        self.strict = bool(strict)
        self.kind = kind
        self._dispatcher: Any = None
        self._ready = False  # declared signatures compiled or loaded
        _ALL[self.key] = self

    @property
    def key(self) -> str:
        return f"{self.__module__}:{self.__qualname__}"

    def __repr__(self) -> str:
        return f"<gaitflow kernel {self.key}>"

    # -- numba's view --------------------------------------------------------------------
    @property
    def dispatcher(self) -> Any:
        if self._dispatcher is None:
            _materialise(self.__module__)
            if self._dispatcher is None:  # the module does not hold it under its name
                self._make()
        return self._dispatcher

    def _make(self) -> None:
        with _LOCK:
            if self._dispatcher is not None:
                return
            if self.kind == "intrinsic":
                from numba.extending import intrinsic as nb_intrinsic

                self._dispatcher = nb_intrinsic(self.py_func)
                return
            import numba
            from numba.core import config

            _light_cache_loads()
            where = _BACKEND.cache_dir(self.py_func)
            if where is None or _NO_CACHE:
                self._dispatcher = numba.njit(cache=not _NO_CACHE, **self.options)(self.py_func)
                return
            saved = config.CACHE_DIR
            try:
                config.CACHE_DIR = where
                self._dispatcher = numba.njit(cache=True, **self.options)(self.py_func)
            finally:
                config.CACHE_DIR = saved

    @property
    def _numba_type_(self) -> Any:
        # numba types a global or module attribute by this: the stand-in is its dispatcher
        if self.strict and self.signatures and not self._ready:
            self._compile_declared()
        return self.dispatcher._numba_type_

    @property
    def targetoptions(self) -> dict:
        # read by numba's inliner (``inline="always"`` helpers referred to as mod.name)
        return self.dispatcher.targetoptions

    # -- calls from Python ---------------------------------------------------------------
    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        if not self._ready:
            _BACKEND.compile([self], self.__qualname__)
            self._compile_declared()
        try:
            return self._dispatcher(*args, **kwargs)
        except Exception as exc:  # a compilation for new types whose cache file failed
            if not _without_cache_after(exc):
                raise
            return self._dispatcher(*args, **kwargs)

    def arg_types(self) -> list[tuple]:
        """The declared signatures as tuples of numba types."""
        from numba.core import sigutils

        return [tuple(sigutils.normalize_signature(s)[0]) for s in self.signatures]

    def _compile_declared(self) -> None:
        """Compile (or load from the cache) every declared signature, in this process."""
        with _LOCK:
            d = self.dispatcher
            if self._ready:
                return
            if self.kind == "njit":
                if not d._can_compile:
                    d.enable_compile()
                for args in self.arg_types():
                    try:
                        d.compile(args)
                    except Exception as exc:  # the cache file could not be written
                        if not _without_cache_after(exc):
                            raise
                        d.compile(args)  # compiled again, kept in memory only
                if self.strict and self.signatures:
                    d.disable_compile()
            self._ready = True


_NO_CACHE = False
_UNWRITABLE = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EFBIG}


def _cache_write_error(exc: BaseException | None) -> OSError | None:
    """The OSError of an unwritable cache (disk full, read-only, no permission) that ``exc``
    is or was caused by (numba may wrap a callee's failure in a typing error)."""
    seen = 0
    while exc is not None and seen < 20:
        if isinstance(exc, OSError) and exc.errno in _UNWRITABLE:
            return exc
        exc, seen = exc.__cause__ or exc.__context__, seen + 1
    return None


def _without_cache_after(exc: BaseException) -> bool:
    """After a failed write of numba's cache: turn the cache off for every kernel of this
    process (compiled code stays in memory), say so once on stderr, and return True; False
    when ``exc`` is not such a failure."""
    global _NO_CACHE
    err = _cache_write_error(exc)
    if err is None:
        return False
    with _LOCK:
        if not _NO_CACHE:
            _NO_CACHE = True
            from numba.core.caching import NullCache

            for k in list(_ALL.values()):
                d = k._dispatcher
                if d is not None and hasattr(d, "_cache"):
                    d._cache = NullCache()
            from numba.core import config

            where = (err.filename or os.environ.get("NUMBA_CACHE_DIR") or config.CACHE_DIR
                     or "the __pycache__ folders beside the kernels' sources")
            try:
                sys.stderr.write(
                    f"gaitflow: warning [kernel-cache]: cannot write the kernel cache ({where}: "
                    f"{err.strerror or err}); the kernels are compiled for this process only "
                    "and compile again next time (fix: free disk space there, or set "
                    "NUMBA_CACHE_DIR to a writable folder with space)\n")
            except (OSError, ValueError):
                pass
    return True


def kernel(*signatures: str, cost: float | None = None, strict: bool = False,
           **options: Any) -> Callable[[Callable[..., Any]], Kernel]:
    """Declare a numba kernel (``numba.njit(cache=True, **options)``); see the module
    docstring.  ``signatures``: argument-type strings, e.g. ``"(f8[:, ::1], i8, b1)"``."""
    for s in signatures:
        if not isinstance(s, str):
            raise TypeError("gaitflow.kin.jit.kernel: signatures are strings such as "
                            "'(f8[:, ::1], i8)'; use @kernel() for no signature")

    def deco(func: Callable[..., Any]) -> Kernel:
        return Kernel(func, signatures, options, cost, strict)

    return deco


def intrinsic(func: Callable[..., Any]) -> Kernel:
    """``numba.extending.intrinsic``, applied when the module's kernels are first compiled (the
    typing function should import what it needs from numba inside its body)."""
    return Kernel(func, (), {}, 0.0, False, kind="intrinsic")


def _materialise(modname: str) -> None:
    """Give the module's globals numba's objects: undeclared kernels (helpers, intrinsics) by
    their dispatchers, so that numba finds them while it compiles this module's kernels;
    declared kernels stay (numba sees their dispatcher through ``_numba_type_``)."""
    with _LOCK:
        if modname in _MATERIALISED:
            return
        first = not _MATERIALISED
        _MATERIALISED.add(modname)
        if first:
            _BACKEND.numba_loaded()
        mod = sys.modules.get(modname) or importlib.import_module(modname)
        g = vars(mod)
        for name, val in list(g.items()):
            if isinstance(val, Kernel) and val.__module__ == modname and val._dispatcher is None:
                val._make()
        for name, val in list(g.items()):
            if isinstance(val, Kernel) and not val.signatures:
                g[name] = val.dispatcher


_LIGHT = False


def _light_cache_loads() -> None:
    """Load cached kernels without numba's lowering registries.

    numba's ``Cache.load_overload`` refreshes the target context before every cache lookup,
    and the first refresh imports every lowering registry (``numba.np.arraymath``,
    ``linalg`` with its BLAS check importing ``scipy.linalg``, ...): start-up time of every
    run that only loads compiled code.  Machine code from the cache needs the runtime's
    symbols (NRT), not the registries: this lookup initialises the runtime only.  A
    compilation still refreshes the context itself (``compiler.compile_extra``), so a kernel
    that is not cached compiles as before.  Left alone when numba's cache class does not have
    the expected methods."""
    global _LIGHT
    if _LIGHT:
        return
    _LIGHT = True
    try:
        from numba.core import caching
        from numba.core.runtime import rtsys
    except ImportError:  # pragma: no cover - another numba layout
        return
    cache_cls = getattr(caching, "Cache", None)
    if cache_cls is None or not all(hasattr(cache_cls, a) for a in (
            "load_overload", "_load_overload", "_guard_against_spurious_io_errors")):
        return  # pragma: no cover

    def load_overload(self: Any, sig: Any, target_context: Any) -> Any:
        rtsys.initialize(target_context)
        with self._guard_against_spurious_io_errors():
            return self._load_overload(sig, target_context)
        return None  # the guard swallowed an I/O error: numba compiles instead

    load_overload.__doc__ = cache_cls.load_overload.__doc__
    cache_cls.load_overload = load_overload


# -- which kernels ------------------------------------------------------------------------
def kernels_of(components: Iterable[Any]) -> list[Kernel]:
    """The declared kernels of stage/source/sink classes or instances: their ``kernels``
    attribute (kernels, or ``"module:qualname"`` / ``"module"`` strings), without
    duplicates, in order."""
    out: dict[str, Kernel] = {}
    for c in components:
        for k in getattr(c, "kernels", ()) or ():
            for kk in resolve(k):
                out.setdefault(kk.key, kk)
    return list(out.values())


def resolve(spec: Any) -> list[Kernel]:
    """The kernels a ``kernels`` entry names: a kernel, ``"module:qualname"``, or
    ``"module"`` (its kernels with signatures)."""
    if isinstance(spec, Kernel):
        return [spec]
    if isinstance(spec, str):
        modname, _, qual = spec.partition(":")
        mod = importlib.import_module(modname)
        if qual:
            obj = getattr(mod, qual)
            return [obj] if isinstance(obj, Kernel) else []
        return [k for k in _ALL.values() if k.__module__ == modname and k.signatures]
    raise TypeError(f"kernels entries are gaitflow.kin.jit kernels or 'module[:name]' strings, "
                    f"not {spec!r}")


def kernels_in(modname: str) -> list[Kernel]:
    """Every kernel the module ``modname`` declares (imported first), with or without
    signatures, intrinsics excepted."""
    importlib.import_module(modname)
    return [k for k in _ALL.values() if k.__module__ == modname and k.kind == "njit"]


def all_kernels() -> list[Kernel]:
    """Every declared kernel with signatures, of every module imported so far."""
    return [k for k in _ALL.values() if k.signatures and k.kind == "njit"]
