"""The world's modules import one another without a circle and without private names.

Read from the source (no import): every `from .x import y` / `import world.x` in
world/, at module level, inside functions and under `if TYPE_CHECKING`, is an edge.
A function-level import that only breaks a cycle would show up here as a cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path

WORLD = Path(__file__).resolve().parents[2] / "world"


def _imports(path: Path) -> list[tuple[str, list[str]]]:
    """(world module imported, names taken from it) for every import in the file."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            if node.level == 1 and node.module:
                out.append((node.module, [a.name for a in node.names]))
            elif node.level == 0 and node.module and node.module.startswith("world."):
                out.append((node.module.removeprefix("world."), [a.name for a in node.names]))
        elif isinstance(node, ast.Import):
            out += [(a.name.removeprefix("world."), []) for a in node.names if a.name.startswith("world.")]
    return out


MODULES = {p.stem: _imports(p) for p in sorted(WORLD.glob("*.py")) if p.stem != "__init__"}


def test_no_import_cycle_in_world():
    graph = {m: {dep.split(".")[0] for dep, _ in imports} for m, imports in MODULES.items()}
    done: set[str] = set()

    def visit(m: str, path: tuple[str, ...]) -> None:
        assert m not in path, "import cycle: " + " -> ".join((*path[path.index(m):], m))
        if m in done:
            return
        for dep in sorted(graph.get(m, ())):
            visit(dep, (*path, m))
        done.add(m)

    for m in graph:
        visit(m, ())


def test_no_private_name_crosses_a_module():
    private = [f"world/{m}.py: {name} from .{dep}" for m, imports in MODULES.items()
               for dep, names in imports for name in names if name.startswith("_")]
    assert private == []


def test_specs_and_reader_are_leaves():
    assert [dep for dep, _ in MODULES["toml_reader"]] == []
    assert [dep for dep, _ in MODULES["specs"]] == ["faultplan"]  # under TYPE_CHECKING only
    src = (WORLD / "specs.py").read_text(encoding="utf-8")
    assert "if TYPE_CHECKING:" in src and src.index("if TYPE_CHECKING:") < src.index("from .faultplan")
