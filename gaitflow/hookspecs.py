"""Hook specifications of gaitflow (pluggy project name ``"gaitflow"``).

Plugins implement these with ``@gaitflow.hookimpl``.  Registration hooks are called once per
process when the plugin manager is built; they never run per block.  A plugin is a module: a
first-party one in ``plugins/``, a third-party one listed under the ``gaitflow`` entry-point
group, or a file/folder given with ``--plugins PATH`` or under ``plugins:`` in a pipeline.
"""
from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

import pluggy

if TYPE_CHECKING:  # pragma: no cover
    from .registry import KindRegistry

hookspec = pluggy.HookspecMarker("gaitflow")
hookimpl = pluggy.HookimplMarker("gaitflow")

__all__ = ["hookspec", "hookimpl"]


@hookspec
def gaitflow_register_types(registry: "KindRegistry") -> None:
    """Register new stream types: ``registry.add(StreamType(...))``."""


@hookspec
def gaitflow_register_stages(registry: "KindRegistry") -> None:
    """Register stage classes (subclasses of :class:`gaitflow.Stage`): ``registry.add(Cls)``.

    Names are namespaced, ``"<plugin>.<stage>"`` (first-party: ``"gaitflow.madgwick"``).
    """


@hookspec
def gaitflow_register_sources(registry: "KindRegistry") -> None:
    """Register source classes (recordings, simulators, live streams)."""


@hookspec
def gaitflow_register_sinks(registry: "KindRegistry") -> None:
    """Register sink classes (MCAP recorder, Foxglove live server, ...)."""


@hookspec
def gaitflow_register_readers(registry: "KindRegistry") -> None:
    """Register importers of vendor files: ``registry.add(Reader)`` where ``Reader.format``
    names the ``gaitflow import --format`` value."""


@hookspec
def gaitflow_register_metrics(registry: "KindRegistry") -> None:
    """Register comparison metrics for ``gaitflow compare``."""


@hookspec
def gaitflow_register_executors(registry: "KindRegistry") -> None:
    """Register batch executors by URL scheme (``local``, ``dask``, ...)."""


@hookspec
def gaitflow_register_formats(registry: "KindRegistry") -> None:
    """Register recording file formats (:class:`gaitflow.recording.RecordingFormat`
    subclasses or instances, named by ``name``): what :mod:`gaitflow.recording` reads and
    writes."""


@hookspec(firstresult=True)
def gaitflow_default_input(pipeline: Any) -> Any:
    """The recording a pipeline that reads ``${input}`` runs on when none is given (a path),
    or None: the simulator plugin returns its bundled demo walk."""


@hookspec(firstresult=True)
def gaitflow_simulated_walk(options: dict) -> Any:
    """A simulated walk with known answers for ``options`` (the simulator's keyword
    arguments), or None: an object with ``streams`` ({topic: (info, block)}), ``recording``
    and ``write(path)``.  The simulator plugin implements it; ``gaitflow.testing`` asks it for
    the walks its generated checks feed to stages."""


@hookspec
def gaitflow_prepare_run(components: list, hooks: Any, quiet: bool) -> None:
    """Called by the engine before a run's first block with the graph's stages, sources and
    sinks (instances) and the hook relay: the ``gaitflow_jit`` plugin compiles their numba
    kernels (:mod:`gaitflow.kin.jit`) here, with a notice and a progress bar unless ``quiet``."""


@hookspec
def gaitflow_add_commands(subparsers: argparse._SubParsersAction, registry: Any) -> None:
    """Add CLI subcommands: ``subparsers.add_parser(name, help=...)``; each parser sets
    ``func=callable(args) -> int`` (the exit code).  Keep the module that defines the
    arguments light (import the work inside ``func``): ``gaitflow --help`` loads every
    plugin's commands."""


@hookspec
def gaitflow_run_summary(pipeline: Any) -> Any:
    """Return a *summary sink* for a run of ``pipeline`` (a resolved
    :class:`gaitflow.pipeline.spec.Pipeline`), or None.

    Called once per run that prints a summary (``gaitflow run`` without ``--quiet``); the
    runner attaches every returned sink to the run with the include patterns of the sink that
    writes the output file, so it sees exactly the streams that file gets, in the same order,
    block by block as they pass (the summary never re-reads the output).  A summary sink is a
    :class:`gaitflow.Sink` with two more methods: ``result() -> dict | None`` (JSON-able,
    after ``close``; None when it has nothing to say) and ``format(result) -> str`` (the lines
    ``gaitflow run`` prints).  It must keep bounded memory (running sums, counts, last rows),
    because it runs on recordings of any length.
    """


@hookspec
def gaitflow_expand_pipeline(doc: Any, registry: Any) -> Any:
    """Rewrite a pipeline document in place before it is checked, or leave it: ``doc`` is the
    interpolated pipeline (``sources``/``stages``/``sinks`` mappings that keep their YAML
    marks), ``registry`` the resolved registry.  A plugin that copies a node names the copy
    ``{id}_{suffix}`` (so ``--set {id}_{suffix}.PARAM=V`` reaches it: such sets wait until
    the expansion has run) and may map a name it did not create to the node that stands for
    it in ``doc.aliases`` (``{name: id}``, or ``{name: None}`` with the reason in
    ``doc.alias_reasons[name]`` when the name does not exist in this run).  Return one line
    saying what was done (``gaitflow validate`` prints it), or None when nothing was."""


@hookspec
def gaitflow_recording_tables() -> Any:
    """Named tables of a recording for the Python API: ``{name: fn}`` where
    ``fn(rec, **options)`` returns a pandas DataFrame built from ``rec`` (a
    :class:`gaitflow.api.RecordingData`; its ``find``/``stream`` give the streams).  The API
    offers them as ``rec.table(name, **options)`` and as the attribute ``rec.<name>``; the
    gait plugin contributes ``strides``, ``events`` and ``summary``."""
