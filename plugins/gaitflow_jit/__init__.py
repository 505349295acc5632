"""gaitflow first-party plugin: jit (registered through the 'gaitflow' entry-point group).

Compiles a run's numba kernels (declared with :func:`gaitflow.kin.jit.kernel`) before its first
block: only the kernels of the graph's stages, sources and sinks (their ``kernels``) and
those other plugins name through ``gaitflow_run_kernels``, only the ones this machine has
not cached yet, spread over worker processes, with a notice and a progress bar on stderr
(:mod:`gaitflow_jit._compile`).  Also sets where the cache lives (beside the sources, under
``NUMBA_CACHE_DIR``, or the user's cache folder when the package folder is read-only).

Commands
--------
``gaitflow warmup``
    compile every registered kernel now (:mod:`gaitflow_jit._cli`).

Without this plugin (``GAITFLOW_DISABLE_PLUGINS=gaitflow_jit``) runs work the same; each
kernel compiles, silently, on its first call.
"""
from __future__ import annotations

from typing import Any

import gaitflow
from gaitflow.kin.jit import Backend, set_backend

from . import _hookspecs as gaitflow_hookspecs  # noqa: F401  (gaitflow_run_kernels)

__all__ = ["compile_kernels", "run_kernels"]


class _LazyBackend(Backend):
    """:class:`gaitflow_jit._compile.JitBackend`, imported on first use (loading the plugin
    stays light: ``gaitflow --help`` loads it)."""

    def _impl(self) -> Any:
        from ._compile import JitBackend

        impl = JitBackend()
        set_backend(impl)
        return impl

    def compile(self, kernels: list, label: str) -> None:
        self._impl().compile(kernels, label)

    def cache_dir(self, func: Any) -> str | None:
        return self._impl().cache_dir(func)

    def numba_loaded(self) -> None:
        self._impl().numba_loaded()


set_backend(_LazyBackend())


def compile_kernels(kernels: Any, **options: Any) -> int:
    """:func:`gaitflow_jit._compile.compile_kernels` (imported on use)."""
    from ._compile import compile_kernels as _compile_kernels

    return _compile_kernels(kernels, **options)


def run_kernels(components: list, hooks: Any) -> list:
    """The kernels a run of ``components`` calls: their own and those of ``gaitflow_run_kernels``."""
    from gaitflow.kin.jit import kernels_of, resolve

    ks = kernels_of(components)
    seen = {k.key for k in ks}
    extra = getattr(hooks, "gaitflow_run_kernels", None) if hooks is not None else None
    for got in (extra(components=components) if extra is not None else []):
        for spec in got or ():
            for k in resolve(spec):
                if k.key not in seen:
                    seen.add(k.key)
                    ks.append(k)
    return ks


@gaitflow.hookimpl
def gaitflow_prepare_run(components: list, hooks: Any, quiet: bool) -> None:
    """Compile the run's kernels that this machine has not cached yet."""
    compile_kernels(run_kernels(components, hooks), quiet=quiet)


@gaitflow.hookimpl
def gaitflow_add_commands(subparsers, registry) -> None:
    from ._cli import register

    register(subparsers)
