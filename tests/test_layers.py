"""The package's layers, read from its source: geometry below everything, agents and assets below envs and the
command lines, and no import circle among the modules' top-level imports."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "asymdex_ms"


def _module(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, top_level_only: bool) -> set:
    """The asymdex_ms modules a file imports: ``from asymdex_ms.x import y`` is asymdex_ms.x.y where that is a
    module, else asymdex_ms.x. A module's own packages (imported before it anyway) are left out."""
    tree = ast.parse(path.read_text())
    modules = {_module(p) for p in PACKAGE.rglob("*.py")}
    found = set()
    commands = [n for n in tree.body if isinstance(n, ast.If) and "__main__" in ast.unparse(n.test)]
    for main in commands:  # what ``python -m`` runs is a command, above every layer
        tree.body.remove(main)
    for node in tree.body if top_level_only else ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found |= {
                f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in modules else node.module for a in node.names
            }
    own = _module(path) if path.is_relative_to(PACKAGE) else ""
    return {m for m in found if m in modules and m != "asymdex_ms" and not (own + ".").startswith(m + ".")}


def _files(layer: str) -> list:
    return [p for p in (PACKAGE / layer).rglob("*.py") if p.name != "__main__.py"]  # a command is above all layers


@pytest.mark.parametrize(
    "layer, forbidden",
    [
        ("geometry", ("asymdex_ms.",)),
        ("agents", ("asymdex_ms.envs", "asymdex_ms.cli")),
        ("assets", ("asymdex_ms.envs", "asymdex_ms.cli", "asymdex_ms.agents")),
    ],
)
def test_lower_layers_import_nothing_above_them(layer, forbidden):
    own = f"asymdex_ms.{layer}"
    bad = {
        f"{p.relative_to(PACKAGE)} imports {m}"
        for p in _files(layer)
        for m in _imports(p, top_level_only=False)
        if m.startswith(forbidden) and not m.startswith(own)
    }
    assert not bad, sorted(bad)


def _circle(graph: dict):
    """An import circle of ``graph`` (module -> imported modules) as a list of modules, or None."""

    def walk(start, node, path):
        for nxt in sorted(graph.get(node, ())):
            if nxt == start:
                return path + [nxt]
            if nxt not in path and (found := walk(start, nxt, path + [nxt])):
                return found
        return None

    return next((c for m in sorted(graph) if (c := walk(m, m, [m]))), None)


def test_no_import_circle():
    """Not even through an import inside a function (which Python tolerates, and which hides a layering fault)."""
    graph = {_module(p): _imports(p, top_level_only=False) for p in PACKAGE.rglob("*.py") if p.name != "__main__.py"}
    assert _circle(graph) is None, _circle(graph)


def test_the_checks_can_fail(tmp_path):
    """The import reader sees an upward import inside a function (as ``assets/objects.py`` once had)."""
    source = tmp_path / "x.py"
    source.write_text("def f():\n    from asymdex_ms.cli import check_env_id\n")
    assert "asymdex_ms.cli" in _imports(source, top_level_only=False)
    assert "asymdex_ms.cli" not in _imports(source, top_level_only=True)
    assert _circle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _circle({"a": {"b"}, "b": {"c"}}) is None
