"""docs/python-api.md: its examples run, in order, in one namespace (the ``bash`` blocks
through the CLI entry point), from a folder holding the bundled pipelines; plus what the
examples do not show (missing pandas, the temporary output of a run)."""
from __future__ import annotations

import gc
import os
import re
import shlex
import sys
from pathlib import Path

import pytest

from gaitflow.cli import main

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "python-api.md"
BLOCK = re.compile(r"^```(\w+)\n(.*?)^```", re.S | re.M)


def blocks() -> list[tuple[str, str]]:
    return [(m.group(1), m.group(2)) for m in BLOCK.finditer(DOC.read_text())]


def test_the_examples_run(tmp_path, monkeypatch, capsys):
    pytest.importorskip("pandas")
    (tmp_path / "pipelines").symlink_to(ROOT / "pipelines")
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    ran = 0
    for lang, code in blocks():
        if lang == "python":
            exec(compile(code, f"{DOC}:block{ran}", "exec"), ns)
            ran += 1
        elif lang == "bash":
            for line in code.splitlines():
                line = line.split("#", 1)[0].strip()
                if not line.startswith("gaitflow "):
                    continue  # pip lines: the environment has them
                if ("c3d" in line and _missing("ezc3d")
                        or "parquet" in line and _missing("pyarrow")):
                    continue  # an optional extra this environment lacks
                assert main(shlex.split(line)[1:]) == 0, line
    assert ran >= 5
    out = capsys.readouterr().out
    assert "mean stride length error" in out and "recording not found" in out
    assert (tmp_path / "walk.mot").exists() and (tmp_path / "walk.out.mcap").exists()


def _missing(mod: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(mod) is None


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    p = tmp_path_factory.mktemp("api") / "walk.mcap"
    assert main(["simulate", "-o", str(p), "--strides", "3"]) == 0
    return p


def test_tables_without_pandas_say_how_to_install(walk, monkeypatch):
    import gaitflow as gf

    rec = gf.load(walk)
    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(gf.GaitflowError, match=r"gaitflow\[pandas\]"):
        rec.table("strides", truth=True)
    s = rec["/imu/left/foot"]  # the numpy side needs no pandas
    assert s.values.shape == (len(s), 9) and s.unit("gyr_x") == "rad/s"


def test_a_run_without_output_cleans_up_its_temporary_file(walk):
    import gaitflow as gf

    res = gf.run(ROOT / "pipelines" / "foot_path.yaml", input=walk)
    out = Path(res.output)
    assert out.exists() and res.find("strides/v1")
    html = res._repr_html_()
    assert "<b>foot_path</b>" in html and "<table>" in html and "/path/position" in html
    assert "<pre>left: 3 strides" in html  # the summary it printed, per leg
    del res
    gc.collect()
    assert not out.exists() and not out.parent.exists()


def test_unknown_topic_names_the_file_and_close_matches(walk):
    import gaitflow as gf

    rec = gf.load(walk)
    with pytest.raises(KeyError, match="did you mean /imu/left/foot"):
        rec["/imu/left/fot"]
    assert os.fspath(walk) in repr(rec)


def test_a_plugin_table_is_offered_by_name_and_an_unknown_one_lists_the_offered(walk):
    import gaitflow as gf
    from gaitflow.registry import get_registry

    class Mine:
        @gf.hookimpl
        def gaitflow_recording_tables(self):
            return {"imu_rows": lambda rec, segment="foot": len(rec[f"/imu/left/{segment}"])}

    pm = get_registry().pm
    plugin = Mine()
    pm.register(plugin, name="test_tables")
    try:
        rec = gf.load(walk)
        assert rec.imu_rows == rec.table("imu_rows", segment="foot") == len(rec["/imu/left/foot"])
        with pytest.raises(gf.GaitflowError, match="(?s)no installed plugin offers.*imu_rows"):
            rec.table("strdies")
        with pytest.raises(AttributeError):
            rec.strdies
    finally:
        pm.unregister(plugin)


def test_a_bad_pipeline_dict_names_the_dict_not_a_scratch_file():
    """The problems of a pipeline given as a dict point at the dict, not at the temporary
    YAML file the run writes it to (which the user never sees)."""
    import gaitflow

    with pytest.raises(gaitflow.GaitflowError) as err:
        gaitflow.run({"gaitflow": 1, "sources": {"rec": {"uses": "gaitflow.mcap_sourc"}},
                      "stages": {}})
    text = str(err.value)
    assert "the pipeline dict: unknown source 'gaitflow.mcap_sourc'" in text, text
    assert "gaitflow-api-" not in text and ".yaml" not in text, text
