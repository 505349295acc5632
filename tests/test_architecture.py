"""The one direction of dependencies (docs/architecture.md), checked on the source itself.

* ``gaitflow/`` never imports a plugin (``gaitflow_*``), by any import statement or by an
  ``importlib.import_module`` of a literal name;
* the framework (``gaitflow/`` without the library ``gaitflow/kin/`` and the test kit
  ``gaitflow/testing/``) does not use the library, apart from two named compatibility names;
* no import cycle among the modules of ``gaitflow/`` (imports at module level: the ones that
  run when a module is imported);
* the framework's size budget: at most 3500 lines of code, counted as ``cloc`` counts them
  (blank lines, comments and docstrings left out).
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "gaitflow"
FRAMEWORK_BUDGET = 3500
#: framework modules that name the library on purpose: the old import paths of the stream
#: vocabulary (``gaitflow.types.IMU_RAW``, resolved lazily) and of the kernel declarations
#: (``gaitflow.jit``), kept for plugins written against them
LIBRARY_ALIASES = {"gaitflow.types", "gaitflow.jit"}


def _modules() -> dict[str, Path]:
    out = {}
    for f in sorted(PKG.rglob("*.py")):
        parts = list(f.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = f
    return out


def _is_package(mod: str, files: dict[str, Path]) -> bool:
    return files[mod].name == "__init__.py"


def _imports(mod: str, files: dict[str, Path], top_level_only: bool) -> set[str]:
    """Absolute names of the modules ``mod`` imports (``from X import y`` counts as X, and as
    X.y when that is a module)."""
    tree = ast.parse(files[mod].read_text(), str(files[mod]))
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    if top_level_only:  # module level, including inside if/try at module level
        stack, nodes = list(tree.body), []
        while stack:
            n = stack.pop()
            nodes.append(n)
            if isinstance(n, ast.If) and "TYPE_CHECKING" in ast.unparse(n.test):
                continue  # not run on import
            if isinstance(n, (ast.If, ast.Try)):
                stack.extend(n.body + n.orelse + getattr(n, "finalbody", []))
                for h in getattr(n, "handlers", []):
                    stack.extend(h.body)
    base = mod.split(".") if _is_package(mod, files) else mod.split(".")[:-1]
    out: set[str] = set()
    for n in nodes:
        if isinstance(n, ast.Import):
            out.update(a.name for a in n.names)
        elif isinstance(n, ast.ImportFrom):
            if n.level:
                stem = ".".join(base[: len(base) - n.level + 1] + ([n.module] if n.module else []))
            else:
                stem = n.module or ""
            out.add(stem)
            out.update(f"{stem}.{a.name}" for a in n.names if f"{stem}.{a.name}" in files)
        elif (isinstance(n, ast.Call) and getattr(n.func, "attr", "") == "import_module"
              and n.args and isinstance(n.args[0], ast.Constant)
              and isinstance(n.args[0].value, str)):
            out.add(n.args[0].value)
    return out


FILES = _modules()


def _framework(mod: str) -> bool:
    return not (mod.startswith("gaitflow.kin") or mod.startswith("gaitflow.testing"))


@pytest.mark.parametrize("mod", sorted(FILES))
def test_no_module_of_gaitflow_imports_a_plugin(mod):
    plugins = sorted(m for m in _imports(mod, FILES, top_level_only=False)
                     if m.split(".")[0].startswith("gaitflow_"))
    assert not plugins, f"{FILES[mod].relative_to(ROOT)} imports plugin code: {plugins}"


def test_the_framework_does_not_use_the_library():
    used = {mod: sorted(m for m in _imports(mod, FILES, top_level_only=False)
                        if m.startswith("gaitflow.kin"))
            for mod in FILES if _framework(mod) and mod not in LIBRARY_ALIASES}
    assert not {m: u for m, u in used.items() if u}


def test_no_import_cycle():
    # a module's own parent packages are initialised before it whatever it imports: an
    # edge to one of them (``from . import hookspecs``) is no cycle
    graph = {m: {d for d in _imports(m, FILES, top_level_only=True)
                 if d in FILES and d != m and not m.startswith(d + ".")}
             for m in FILES}
    index, low, on, stack, cycles, counter = {}, {}, set(), [], [], [0]

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for m in sorted(graph):
        if m not in index:
            visit(m)
    assert not cycles, f"import cycles: {cycles}"


def _code_lines(path: Path) -> int:
    """Lines of code as cloc counts them: not blank, not only a comment, not in a docstring."""
    src = path.read_text()
    lines = src.splitlines()
    doc: set[int] = set()
    for n in ast.walk(ast.parse(src)):
        body = getattr(n, "body", None)
        if (isinstance(n, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
                and body and isinstance(body[0], ast.Expr)
                and isinstance(body[0].value, ast.Constant) and isinstance(body[0].value.value, str)):
            doc.update(range(body[0].lineno, body[0].end_lineno + 1))
        if isinstance(n, (ast.Module, ast.ClassDef)):  # attribute docstrings
            for a, b in zip(n.body, n.body[1:]):
                if (isinstance(a, (ast.Assign, ast.AnnAssign)) and isinstance(b, ast.Expr)
                        and isinstance(b.value, ast.Constant) and isinstance(b.value.value, str)):
                    doc.update(range(b.lineno, b.end_lineno + 1))
    return sum(1 for i, line in enumerate(lines, 1)
               if line.strip() and not line.strip().startswith("#") and i not in doc)


def test_the_framework_stays_within_its_size_budget():
    sizes = {m: _code_lines(f) for m, f in FILES.items() if _framework(m)}
    total = sum(sizes.values())
    biggest = sorted(sizes.items(), key=lambda kv: -kv[1])[:5]
    assert total <= FRAMEWORK_BUDGET, (
        f"the framework holds {total} lines of code (budget {FRAMEWORK_BUDGET}); the largest "
        f"modules: {biggest}. Move what a user could swap into a plugin (docs/architecture.md)")
