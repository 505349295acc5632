"""Hooks the jit plugin offers to other plugins (added to the plugin manager by the registry,
see :func:`gaitflow.registry.get_registry`)."""
from __future__ import annotations

from typing import Any

import gaitflow


@gaitflow.hookspec
def gaitflow_run_kernels(components: list) -> Any:
    """Kernels (:mod:`gaitflow.kin.jit`) a run of these stages, sources and sinks will call
    besides their own ``kernels``, e.g. an encoder a sink loads through a hook; compiled
    with them before the run.  Implement it with ``@gaitflow.hookimpl(optionalhook=True)``
    so that the plugin also loads when gaitflow_jit is disabled."""
