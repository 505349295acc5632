"""Running a pipeline file: the library entry point behind ``gaitflow run``.

``run_pipeline(path, input=..., output=...)`` loads and validates the pipeline, builds the graph,
adds the default MCAP sink when the pipeline names none, runs it, and returns the
:class:`~gaitflow.engine.RunResult` plus the output path.  A run is a pure function of the
resolved pipeline and its inputs.
"""
from __future__ import annotations

__all__ = ["run_pipeline", "default_output_path", "RunOutcome", "prepare_graph"]

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from .engine import DEFAULT_BLOCK_SIZE, Engine, Graph, RunResult, SinkSpec
from .errors import GaitflowError, InputError
from .pipeline import build_graph, load_pipeline
from .pipeline.spec import Pipeline
from .registry import Registry, get_registry


@dataclass
class RunOutcome:
    result: RunResult
    output: str | None
    input: str | None
    pipeline: Pipeline


def default_output_path(pipeline: Pipeline, input: str | None) -> str:
    stem = Path(input).stem if input else "demo"
    variant = f".{pipeline.variant}" if pipeline.variant else ""
    return str(Path("runs") / f"{stem}.{pipeline.name}{variant}.mcap")


def _needs(pl: Pipeline, token: str) -> bool:
    return token in repr(pl.doc)


def resolve_input(pl: Pipeline, input: str | None) -> str | None:
    """The input path: as given, else the bundled simulated demo walk if the pipeline reads
    ``${input}``."""
    if input is not None:
        if not Path(input).exists():
            raise InputError(f"input file not found: {input}", file=input,
                             fix="give an existing .mcap recording (make one with "
                                 "`gaitflow import` or `gaitflow simulate`)")
        return input
    if not _needs(pl, "${input}"):
        return None
    try:
        from .testing.simulate import default_walk_path
    except ImportError as exc:  # pragma: no cover - the simulator ships with gaitflow
        raise GaitflowError("no input given and the bundled demo walk is unavailable",
                            fix="give -i INPUT.mcap") from exc
    return str(default_walk_path())


def prepare_graph(path: str, *, input: str | None = None, output: str | None = None,
                  sets: list[str] | None = None, variant: str | None = None,
                  plugin_paths: list[str] | None = None, live: bool = False,
                  registry: Registry | None = None) -> tuple[Graph, Pipeline, str | None,
                                                             str | None]:
    pl = load_pipeline(path, sets=sets, variant=variant)
    registry = get_registry(list(plugin_paths or []) + pl.plugin_paths()) if (
        registry is None or pl.plugin_paths()) else registry
    pl.input = resolve_input(pl, input)
    if output is None and (_needs(pl, "${output}") or not pl.doc.get("sinks")):
        output = default_output_path(pl, input)
        Path(output).parent.mkdir(parents=True, exist_ok=True)
    pl.output = output
    graph = build_graph(pl, registry, live=live)
    if not graph.sinks and output:
        sink_cls = registry.sinks.get("gaitflow.mcap_sink")
        graph.sinks.append(SinkSpec(sink=sink_cls(path=output), include=["*"], id="out"))
    return graph, pl, pl.input, output


def run_pipeline(path: str, *, input: str | None = None, output: str | None = None,
                 sets: list[str] | None = None, variant: str | None = None,
                 plugin_paths: list[str] | None = None, block_size: int = DEFAULT_BLOCK_SIZE,
                 progress: Callable[[float], None] | None = None,
                 registry: Registry | None = None, live: bool = False) -> RunOutcome:
    graph, pl, inp, out = prepare_graph(path, input=input, output=output, sets=sets,
                                        variant=variant, plugin_paths=plugin_paths,
                                        registry=registry, live=live)
    result = Engine(graph, block_size=block_size, progress=progress).run()
    return RunOutcome(result=result, output=out, input=inp, pipeline=pl)


def jsonable(obj: Any) -> Any:
    import numpy as np

    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return obj
