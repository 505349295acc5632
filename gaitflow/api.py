"""The Python API: recordings and pipeline runs as numpy arrays and pandas tables.

::

    import gaitflow as gf

    rec = gf.load("walk.mcap")                      # any recording (import, simulate, run output)
    acc = rec["/imu/left/foot"]                     # a Stream: t_s [s], values, fields, units
    res = gf.run("pipelines/madgwick_ccd.yaml", input="walk.mcap",
                 set={"orient_foot.beta": 0.05}, variant="shoe")
    res.strides                                     # pandas DataFrame, one row per stride
    res.events, res.summary                         # DataFrames (tables of the gait plugin)

Comparisons (``gaitflow compare``) belong to the gait plugin: ``from gaitflow_gait.api
import compare`` (``docs/python-api.md``).

The facade is thin on purpose: :func:`run` is :func:`gaitflow.runner.run_pipeline` (the same
code as ``gaitflow run``), a run's streams are read back from its output file
(:mod:`gaitflow.recording`), so what a notebook sees is what ``gaitflow export`` and
``gaitflow report`` see.  Values are SI (``docs/conventions.md``): every stream carries its
fields' units, stride-table columns name theirs (``_s``, ``_m``, ``_deg``).  pandas is an
optional extra (``pip install 'gaitflow[pandas]'``); the numpy side works without it.
"""
from __future__ import annotations

__all__ = ["load", "run", "Stream", "RecordingData", "Run"]

import fnmatch
import html
import json
import os
import shutil
import tempfile
import weakref
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from .errors import GaitflowError, InputError

PathLike = str | os.PathLike[str]


def _pandas() -> Any:
    try:
        import pandas as pd  # type: ignore[import-not-found]
    except ImportError:
        raise GaitflowError("this table is a pandas DataFrame, and pandas is not installed",
                            fix="pip install 'gaitflow[pandas]' (or pip install pandas); the "
                                "numpy arrays (Stream.values, Stream.t_s) need no pandas"
                            ) from None
    return pd


# -- streams ---------------------------------------------------------------------------------
class Stream:
    """One stream of a recording: ``t_ns`` (int64 ns, the recording's time base), ``t_s``
    (float seconds), ``values`` (n x k, SI units), ``fields`` and ``units`` (one per column),
    and what the file says about it (``info``: type, rate, segment, side, provenance).
    ``stream["acc_z"]`` is one column; :meth:`to_frame` a DataFrame indexed by ``t_s``."""

    def __init__(self, topic: str, info: Any, block: Any) -> None:
        self.topic = topic
        self.info = info
        self.t_ns = block.t_ns
        self.values = block.values

    @property
    def t_s(self) -> np.ndarray:
        return self.t_ns / 1e9

    @property
    def fields(self) -> tuple[str, ...]:
        return tuple(self.info.type.fields)

    @property
    def units(self) -> tuple[str, ...]:
        return tuple(self.info.type.units)

    @property
    def type(self) -> str:
        return str(self.info.type.name)

    @property
    def rate_hz(self) -> float:
        return float(self.info.rate_hz)

    @property
    def side(self) -> str:
        return str(self.info.side)

    @property
    def segment(self) -> str:
        return str(self.info.segment)

    @property
    def frame(self) -> str:
        return str(self.info.type.frame)

    def unit(self, field: str) -> str:
        """The unit of ``field`` (``"m/s^2"``, ``"rad"``, ``"1"`` for dimensionless)."""
        return self.units[self._index(field)]

    def _index(self, field: str) -> int:
        try:
            return self.fields.index(field)
        except ValueError:
            raise KeyError(f"{self.topic} has no field {field!r}; its fields: "
                           f"{', '.join(self.fields)}") from None

    def __getitem__(self, field: str) -> np.ndarray:
        return self.values[:, self._index(field)]

    def __len__(self) -> int:
        return len(self.t_ns)

    def to_frame(self) -> Any:
        """A pandas DataFrame: index ``t_s`` [s], one column per field; the units are in
        ``df.attrs["units"]`` (field -> unit)."""
        pd = _pandas()
        df = pd.DataFrame(np.asarray(self.values), columns=list(self.fields),
                          index=pd.Index(self.t_s, name="t_s"))
        df.attrs["units"] = dict(zip(self.fields, self.units))
        df.attrs["topic"] = self.topic
        return df

    def __repr__(self) -> str:
        units = sorted(set(self.units))
        where = " ".join(x for x in (self.side, self.segment) if x)
        rate = f", {self.rate_hz:g} Hz" if self.rate_hz else ""
        return (f"<Stream {self.topic} {self.type}: {len(self)} rows x {len(self.fields)} "
                f"[{', '.join(units)}]{rate}{', ' + where if where else ''}>")


# -- recordings ------------------------------------------------------------------------------
class RecordingData:
    """A recording file opened for analysis (:func:`load`): streams are read on first use.

    ``topics``, ``infos`` (topic -> :class:`~gaitflow.types.StreamInfo`), ``meta`` (the
    recording metadata: subject, sensors, truth definitions), ``provenance`` (the run that
    wrote the file: pipeline, parameters, versions; None for an imported recording),
    ``partial`` / ``problems`` (a file whose writer stopped early)."""

    def __init__(self, path: PathLike) -> None:
        from .recording import recording_meta, stream_infos

        self.path = str(path)
        if not Path(self.path).exists():
            raise InputError(f"recording not found: {self.path}", file=self.path,
                             fix="give an existing .mcap file (gaitflow import / simulate / run "
                                 "make them)")
        self.infos = dict(stream_infos(self.path))
        self.meta = recording_meta(self.path)
        self._cache: dict[str, Stream] = {}
        self._head: Any = None
        self._summary: dict[str, Any] | None = None

    # what the file says
    def _header(self) -> Any:
        if self._head is None:
            from .recording import read_recording

            self._head = read_recording(self.path, [])
        return self._head

    @property
    def provenance(self) -> dict[str, Any] | None:
        return self._header().run

    @property
    def partial(self) -> bool:
        return bool(self._header().partial)

    @property
    def problems(self) -> list[str]:
        return list(self._header().problems)

    @property
    def topics(self) -> list[str]:
        return list(self.infos)

    def __contains__(self, topic: object) -> bool:
        return topic in self.infos

    # streams
    def stream(self, topic: str) -> Stream:
        """The stream on ``topic`` (read from the file once, then kept)."""
        if topic not in self._cache:
            if topic not in self.infos:
                import difflib

                close = difflib.get_close_matches(topic, self.topics, n=3)
                raise KeyError(f"{self.path} has no topic {topic!r}"
                               + (f"; did you mean {' or '.join(close)}?" if close else
                                  f"; its topics: {', '.join(self.topics)}"))
            self._read([topic])
        return self._cache[topic]

    __getitem__ = stream

    def streams(self, pattern: str = "*") -> dict[str, Stream]:
        """Every stream whose topic matches the shell-style ``pattern`` (``"/truth/*"``)."""
        want = [t for t in self.topics if fnmatch.fnmatchcase(t, pattern)]
        self._read([t for t in want if t not in self._cache])
        return {t: self._cache[t] for t in want}

    def find(self, type_name: str, *, side: str | None = None, segment: str | None = None,
             truth: bool = False) -> list[Stream]:
        """The streams of one type (``"joint_angles/v1"``), upstream first; the estimate's
        (``truth=False``) or the recording's truth (``/truth/...``); raw IMU streams and
        visualisation channels are left out."""
        from .recording import select_streams

        out = select_streams(self.infos, type_name, truth=truth, side=side, segment=segment)
        self._read([t for t in out if t not in self._cache])
        return [self._cache[t] for t in out]

    def _read(self, topics: list[str]) -> None:
        if not topics:
            return
        from .recording import read_recording

        rec = read_recording(self.path, topics)
        for t in topics:
            info, blk = rec.streams[t]
            self._cache[t] = Stream(t, info, blk)

    # tables contributed by plugins (hook gaitflow_recording_tables)
    def table(self, name: str, **options: Any) -> Any:
        """The plugin-provided table ``name`` of this recording as a pandas DataFrame
        (``strides``, ``events``, ``summary`` from the gait plugin; ``truth=True`` gives the
        recording's truth where the table has one)."""
        makers = _tables()
        if name not in makers:
            raise GaitflowError(f"no installed plugin offers a table {name!r}",
                                fix="tables offered: " + (", ".join(sorted(makers)) or
                                                          "none (install the gait plugin)"))
        return makers[name](self, **options)

    def __getattr__(self, name: str) -> Any:  # rec.strides == rec.table("strides")
        if not name.startswith("_") and name in _tables():
            return self.table(name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def summary_dict(self) -> dict[str, Any]:
        """The run summary as plain data: what ``gaitflow run`` prints and ``gaitflow export
        --summary`` writes, computed by the plugins' summary sinks (hook
        ``gaitflow_run_summary``) from this file's streams in time order (``rec.summary`` is
        the gait plugin's table of it)."""
        if self._summary is None:
            self._summary = _summarize_file(self.path)
        return self._summary

    # display
    def _describe_rows(self) -> list[tuple[str, str, str, str, str, str]]:
        from .recording import describe

        try:
            chans = {c["topic"]: c for c in describe(self.path).get("channels", [])}
        except GaitflowError:
            chans = {}
        rows = []
        for t, info in self.infos.items():
            c = chans.get(t, {})
            dur = c.get("duration_s")
            rows.append((t, info.type.name, str(c.get("rows", "")),
                         f"{dur:.2f}" if isinstance(dur, (int, float)) else "",
                         f"{info.rate_hz:g}" if info.rate_hz else "",
                         " ".join(x for x in (info.side, info.segment) if x)))
        return rows

    def _html_head(self) -> str:
        return f"<b>{html.escape(Path(self.path).name)}</b> <code>{html.escape(self.path)}</code>"

    def _repr_html_(self) -> str:
        rows = self._describe_rows()
        head = self._html_head()
        if self.partial:
            head += " <b style='color:#b00'>partial</b>: " + html.escape(
                "; ".join(self.problems) or "the writer stopped early")
        table = ["<table><thead><tr><th>topic</th><th>type</th><th>rows</th><th>s</th>"
                 "<th>Hz</th><th>side / segment</th></tr></thead><tbody>"]
        for r in rows:
            table.append("<tr>" + "".join(f"<td>{html.escape(x)}</td>" for x in r) + "</tr>")
        table.append("</tbody></table>")
        return f"<div>{head}{self._html_extra()}{''.join(table)}</div>"

    def _html_extra(self) -> str:
        return ""

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.path}: {len(self.infos)} streams>"


def _summarize_file(path: str) -> dict[str, Any]:
    """Feed a file's streams, in time order, to the summary sinks the plugins offer (the same
    sinks ``gaitflow run`` attaches to a run)."""
    from .recording import open_reader, recording_meta
    from .registry import get_registry
    from .stage import RunContext

    reg = get_registry()
    sinks = [s for s in reg.pm.hook.gaitflow_run_summary(pipeline=None) if s is not None]
    if not sinks:
        raise GaitflowError("no installed plugin computes run summaries",
                            fix="install gaitflow with its first-party plugins (the gait "
                                "plugin offers the summary)")
    reader = open_reader(path)
    try:
        infos = dict(reader.infos)
        ctx = RunContext(recording=recording_meta(path), stage_id="summary", variant="",
                         pipeline={})
        for s in sinks:
            s.open(infos, ctx)
        for topic, blk in reader:
            for s in sinks:
                s.write(topic, blk)
        for s in sinks:
            s.close(True)
    finally:
        reader.close()
    merged: dict[str, Any] = {}
    for s in sinks:
        res = s.result()
        if res:
            merged.update(res)
    merged["file"] = path
    return merged


def _tables() -> dict[str, Any]:
    from .registry import get_registry

    out: dict[str, Any] = {}
    for d in get_registry().pm.hook.gaitflow_recording_tables():
        out.update(d or {})
    return out


def load(path: PathLike) -> RecordingData:
    """Open a recording file (``.mcap``: imported, simulated or written by a run)."""
    return RecordingData(path)


# -- runs ------------------------------------------------------------------------------------
def _set_items(set: Mapping[str, Any] | Iterable[str] | None) -> list[str]:
    """``{"orient_foot.beta": 0.05}`` or ``["orient_foot.beta=0.05"]`` -> ``--set`` items
    (values written as JSON, which the pipeline loader reads as YAML)."""
    if set is None:
        return []
    if isinstance(set, Mapping):
        return [f"{k}={json.dumps(v)}" for k, v in set.items()]
    if isinstance(set, str):
        return [set]
    return [str(x) for x in set]


def _here_replaced(obj: Any, here: str) -> Any:
    if isinstance(obj, dict):
        return {k: _here_replaced(v, here) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_here_replaced(v, here) for v in obj]
    if isinstance(obj, str):
        return obj.replace("${here}", here)
    return obj


class _Scratch:
    """A temporary folder removed when its owner is garbage-collected (or at exit)."""

    def __init__(self, owner: Any) -> None:
        self.path = Path(tempfile.mkdtemp(prefix="gaitflow-api-"))
        self._fin = weakref.finalize(owner, shutil.rmtree, str(self.path), True)


def _pipeline_file(pipeline: PathLike | Mapping[str, Any], scratch_owner: Any
                   ) -> tuple[str, "_Scratch | None"]:
    """A pipeline file path for ``pipeline`` (a path, or a document as a dict, written as YAML
    to a temporary folder; its relative ``plugins:`` and ``${here}`` mean the current
    folder)."""
    if isinstance(pipeline, Mapping):
        import yaml

        doc = _here_replaced(dict(pipeline), os.getcwd())
        if doc.get("plugins"):
            doc["plugins"] = [str(Path(p).resolve()) for p in doc["plugins"]]
        scratch = _Scratch(scratch_owner)
        name = str(doc.get("name") or "pipeline")
        safe = "".join(c if c.isalnum() or c in "_-" else "_" for c in name)
        path = scratch.path / f"{safe}.yaml"
        path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
        return str(path), scratch
    return str(pipeline), None


class Run(RecordingData):
    """What :func:`run` produced: its output file opened as a :class:`RecordingData` (streams,
    ``strides``, ``events``, ``summary``), plus the run itself: ``pipeline`` (name),
    ``variant``, ``input``, ``output``, ``stage_seconds`` (stage id -> s), ``wall_s`` and
    ``result`` (the :class:`~gaitflow.engine.RunResult` of the run)."""

    def __init__(self, result: Any, scratch: "_Scratch | None" = None) -> None:
        self.result = result
        self._scratch = scratch  # keeps a temporary output alive as long as this object
        out = getattr(result, "output", None)
        if not out:
            raise GaitflowError("the run wrote no output file, so there is nothing to read",
                                fix="give output=PATH, or a pipeline with an MCAP sink")
        super().__init__(out)
        summary = getattr(result, "summary", None)
        self._summary = dict(summary) if summary else None
        engine_result = getattr(result, "result", result)  # RunOutcome(result=...) or RunResult
        self.stage_seconds: dict[str, float] = dict(getattr(engine_result, "stage_seconds", {}))
        self.wall_s = float(getattr(engine_result, "wall_s", float("nan")))
        self.rows: dict[str, int] = dict(getattr(engine_result, "rows", {}))
        pl = getattr(result, "pipeline", None)
        self.pipeline = getattr(pl, "name", None)
        self.variant = getattr(pl, "variant", "") or ""
        self.input = getattr(result, "input", None)
        self.output = out
        self.summary_problems = list(getattr(result, "summary_problems", []) or [])

    def _html_head(self) -> str:
        what = html.escape(str(self.pipeline or "run"))
        if self.variant:
            what += f" (variant {html.escape(self.variant)})"
        src = html.escape(Path(self.input).name) if self.input else "no input"
        return (f"<b>{what}</b> on {src} in {self.wall_s:.2f} s &rarr; "
                f"<code>{html.escape(self.output)}</code>")

    def _html_extra(self) -> str:
        text = getattr(self.result, "summary_text", "")
        return f"<pre>{html.escape(text)}</pre>" if text else ""

    def __repr__(self) -> str:
        v = f" variant {self.variant}" if self.variant else ""
        return f"<Run {self.pipeline}{v} -> {self.output}: {len(self.infos)} streams>"


def run(pipeline: PathLike | Mapping[str, Any], input: PathLike | None = None, *,
        output: PathLike | None = None, set: Mapping[str, Any] | Iterable[str] | None = None,
        variant: str | None = None, plugins: Iterable[PathLike] = (),
        block_size: int | None = None, summary: bool = True) -> Run:
    """Run a pipeline (a YAML file, or the same document as a dict) on ``input`` (None: the
    pipeline's default, the bundled simulated walk for the first-party pipelines), with
    ``set`` overrides (``{"orient_foot.beta": 0.05}`` or ``["orient_foot.beta=0.05"]``) and
    a named ``variant``, exactly as ``gaitflow run``.  ``output``: where to keep the run's
    MCAP file; None writes it to a temporary folder removed with the returned :class:`Run`."""
    from .defaults import DEFAULT_BLOCK_SIZE
    from .runner import run_pipeline

    holder = type("_Holder", (), {})()  # owns the scratch folder until the Run takes it
    path, scratch = _pipeline_file(pipeline, holder)
    out = output
    if out is None:
        scratch = scratch or _Scratch(holder)
        out = scratch.path / "run.mcap"
    try:
        res = run_pipeline(path, input=str(input) if input is not None else None,
                           output=str(out), sets=_set_items(set), variant=variant,
                           plugin_paths=[str(p) for p in plugins],
                           block_size=block_size or DEFAULT_BLOCK_SIZE, summary=summary)
    except GaitflowError as exc:  # a dict's problems: not at a line of a scratch file
        if isinstance(pipeline, Mapping):
            for p in exc.problems:
                if p.file == path:
                    p.file, p.line, p.col = "the pipeline dict", None, None
        raise
    result = Run(res, scratch)
    if scratch is not None:  # the folder now lives as long as the Run
        scratch._fin.detach()
        scratch._fin = weakref.finalize(result, shutil.rmtree, str(scratch.path), True)
    return result
