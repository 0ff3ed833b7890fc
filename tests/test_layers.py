"""The package's layers point down and nothing imports in a cycle.

Read from the source (every ``import`` and ``from ... import``, inside functions too), not from
``sys.modules``: a cycle hidden in a function body breaks the layering as much as one at the
top of a file. The order is stated in ``kinect_eval/__init__.py`` and ``docs/api.md``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "kinect_eval"

#: each layer may import only the layers before it (and itself); the core modules lie loose
#: at the top of the package, every other layer is a sub-package
LAYERS: list[tuple[str, ...]] = [
    ("errors", "joints", "recordings", "segments", "results"),
    ("io",),
    ("reference",),
    ("alignment",),
    ("fusion",),
    ("session",),
    ("evaluation",),
    ("simulate",),
    ("report",),
    ("pipeline",),
]
#: what ``kinect_eval/io/`` may import of the package besides itself
IO_MAY_IMPORT = {"errors", "joints", "recordings"}


def _module_name(path: Path, package: Path = PACKAGE) -> str:
    parts = list(path.relative_to(package.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def import_graph(package: Path = PACKAGE) -> dict[str, set[str]]:
    """Module -> the package's modules it imports (``from kinect_eval.x import y`` counts as an
    import of ``kinect_eval.x.y`` when that is a module, else of ``kinect_eval.x``)."""
    files = {_module_name(p, package): p for p in package.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in files.items():
        is_pkg = path.name == "__init__.py"
        here = name if is_pkg else name.rsplit(".", 1)[0]
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = here.split(".")
                    base = base[: len(base) - (node.level - 1)]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                for alias in node.names:
                    full = f"{target}.{alias.name}"
                    deps.add(full if full in files else target)
            elif isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
        graph[name] = {d for d in deps if d in files and d != name}
    return graph


def _layer(module: str) -> int | None:
    parts = module.split(".")
    if len(parts) < 2:
        return None  # kinect_eval itself (its __version__)
    for i, names in enumerate(LAYERS):
        if parts[1] in names:
            return i
    raise AssertionError(f"{module} belongs to no layer: add it to LAYERS and the docs")


def layer_violations(graph: dict[str, set[str]]) -> list[str]:
    bad = []
    for mod, deps in graph.items():
        lm = _layer(mod)
        for d in deps:
            ld = _layer(d)
            if lm is None or ld is None:
                continue
            if ld > lm:
                bad.append(f"{mod} -> {d} (layer {LAYERS[lm]} imports {LAYERS[ld]})")
            if mod.split(".")[1] == "io" and d.split(".")[1] not in IO_MAY_IMPORT | {"io"}:
                bad.append(f"{mod} -> {d} (io imports only errors, joints and recordings)")
    return sorted(bad)


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected component of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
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
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_layers_point_down() -> None:
    assert layer_violations(import_graph()) == []


def test_no_import_cycle() -> None:
    assert cycles(import_graph()) == []


def test_at_most_ten_modules_at_the_top() -> None:
    loose = sorted(p.name for p in PACKAGE.glob("*.py"))
    assert len(loose) <= 10, loose


def test_the_checks_catch_what_they_are_for(tmp_path: Path) -> None:
    """A planted upward import, an io module importing a stage and a cycle are each found."""
    pkg = tmp_path / "kinect_eval"
    for sub in ("io", "fusion", "evaluation"):
        (pkg / sub).mkdir(parents=True)
        (pkg / sub / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "errors.py").write_text("")
    (pkg / "io" / "c3d.py").write_text("from kinect_eval.errors import X\n")
    (pkg / "io" / "bad.py").write_text("def f():\n    from kinect_eval.fusion import ekf\n")
    (pkg / "fusion" / "ekf.py").write_text("from kinect_eval.evaluation.score import s\n")
    (pkg / "evaluation" / "score.py").write_text(
        "import kinect_eval.fusion.ekf\nfrom kinect_eval.io import c3d\n")
    graph = import_graph(pkg)
    bad = layer_violations(graph)
    assert any(b.startswith("kinect_eval.io.bad -> kinect_eval.fusion.ekf") for b in bad)
    assert any(b.startswith("kinect_eval.fusion.ekf -> kinect_eval.evaluation.score")
               for b in bad)
    assert not any(b.startswith("kinect_eval.evaluation.score -> kinect_eval.io") for b in bad)
    assert cycles(graph) == [["kinect_eval.evaluation.score", "kinect_eval.fusion.ekf"]]


@pytest.mark.parametrize("doc", ["kinect_eval/__init__.py", "docs/api.md"])
def test_the_layers_are_stated(doc: str) -> None:
    text = (PACKAGE.parent / doc).read_text(encoding="utf-8")
    for names in LAYERS[1:]:
        assert f"{names[0]}" in text


def test_every_sub_package_is_shipped() -> None:
    """A wheel holds only the packages pyproject.toml lists: a new sub-package must be there."""
    import tomllib

    listed = set(tomllib.loads((PACKAGE.parent / "pyproject.toml").read_text())
                 ["tool"]["setuptools"]["packages"])
    found = {_module_name(p.parent / "__init__.py") for p in PACKAGE.rglob("__init__.py")}
    assert found - listed == set()


def _longest(paths: list[Path]) -> list[tuple[int, str]]:
    rows = []
    for p in paths:
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                rows.append((node.end_lineno - node.lineno + 1,  # type: ignore[operator]
                             f"{p.relative_to(PACKAGE.parent)}:{node.lineno} {node.name}"))
    return sorted(rows, reverse=True)


def test_no_function_over_100_lines() -> None:
    """From the ``def`` line to its last line, decorators excluded, compiled kernels too."""
    paths = [*PACKAGE.rglob("*.py"), *(PACKAGE.parent / "cli").rglob("*.py")]
    assert [r for r in _longest(paths) if r[0] > 100] == []


def test_no_ticket_numbers_in_code_docs_or_data() -> None:
    """Code and what users read say what a thing does, not which ticket asked for it."""
    import re

    root = PACKAGE.parent
    files = [*PACKAGE.rglob("*.py"), *(root / "cli").rglob("*.py"), *(root / "docs").glob("*.md"),
             *(root / "protocols").rglob("*.toml"), root / "README.md", root / "Makefile",
             root / "pyproject.toml", root / ".ci" / "run"]
    pat = re.compile(r"\bissues? #?\d+", re.IGNORECASE)
    hits = [f"{p.relative_to(root)}: {m.group(0)}" for p in files if p.is_file()
            for m in pat.finditer(p.read_text(encoding="utf-8"))]
    assert hits == []
