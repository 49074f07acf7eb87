"""The package's folders are its layers: no module imports a layer above its own, and nothing
imports in a cycle at import time (read from the source, so a lazy import counts too)."""

from __future__ import annotations

import ast
from pathlib import Path

import fjmpc_lab

PACKAGE = Path(fjmpc_lab.__file__).parent
#: lowest first; a module may import its own layer and those below
LAYERS = (
    ("fjmpc_lab.errors", "fjmpc_lab.textfile", "fjmpc_lab.version"),
    ("fjmpc_lab.engine",),
    ("fjmpc_lab.runs",),
    ("fjmpc_lab.analysis",),
    ("fjmpc_lab.session",),
    ("fjmpc_lab.lessons",),
    ("fjmpc_lab.app.infra",),
    ("fjmpc_lab.app.views",),
    ("fjmpc_lab.app",),
    ("fjmpc_lab.cli", "fjmpc_lab.devtools", "fjmpc_lab"),
)


def _layer(module: str) -> int:
    best, depth = None, -1
    for i, prefixes in enumerate(LAYERS):
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and p.count(".") > depth:
                best, depth = i, p.count(".")
    assert best is not None, module
    return best


def _modules() -> dict[str, ast.Module]:
    out = {}
    for f in sorted(PACKAGE.rglob("*.py")):
        parts = f.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = ast.parse(f.read_text(), str(f))
    return out


def _imports(tree: ast.AST, top_only: bool) -> set[str]:
    nodes = tree.body if top_only and isinstance(tree, ast.Module) else ast.walk(tree)
    found = set()
    for n in nodes:
        if isinstance(n, ast.ImportFrom) and n.module and n.module.split(".")[0] == "fjmpc_lab" and n.level == 0:
            found.add(n.module)
        elif isinstance(n, ast.Import):
            found |= {a.name for a in n.names if a.name.split(".")[0] == "fjmpc_lab"}
    return found


def test_no_module_imports_a_layer_above_its_own() -> None:
    modules = _modules()
    assert len(modules) > 60 and "fjmpc_lab.engine.plant" in modules  # the walk found the package
    wrong = sorted(
        f"{name} (layer {_layer(name)}) imports {dep} (layer {_layer(dep)})"
        for name, tree in modules.items()
        for dep in _imports(tree, top_only=False)
        if _layer(dep) > _layer(name)
    )
    assert not wrong, "\n".join(wrong)


def test_nothing_imports_in_a_cycle_at_import_time() -> None:
    modules = _modules()
    graph = {n: {d for d in _imports(t, top_only=True) if d in modules and d != n} for n, t in modules.items()}
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for dep in sorted(graph[node]):
            if state.get(dep) == 1:
                cycles.append(path[path.index(dep) :] + [dep] if dep in path else [node, dep])
            elif dep not in state:
                visit(dep, [*path, dep])
        state[node] = 2

    for name in sorted(graph):
        if name not in state:
            visit(name, [name])
    assert not cycles, cycles


def test_the_check_sees_a_violation() -> None:
    """The rule is not vacuous: a runs module importing the app would be found."""
    tree = ast.parse("from fjmpc_lab.app.server import serve\n")
    (dep,) = _imports(tree, top_only=False)
    assert _layer(dep) > _layer("fjmpc_lab.runs.simulate")
