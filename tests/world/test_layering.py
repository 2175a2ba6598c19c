"""The packages import one another in a declared layer order, without a circle and without private names.

Read from the source (no import): every `import x` / `from x import y` in protocol/,
agents/, world/ and zenform/, at module level, inside functions and under
`if TYPE_CHECKING`, is an edge to the module it names (`from pkg import mod` is an edge to
`pkg.mod` when that is a module, else to `pkg` itself). A function-level import that
only breaks a circle at run time shows up here as a circle. A package's `__init__` being
run before its modules is not an edge: `world/__init__.py` is the facade users import
from, the top of the world's layers.

`LAYERS` is the order, lowest first: a module may import its own layer or a lower one,
never a higher one. A module's layer is that of the longest entry naming it (an entry
names a module and everything under it), so one module can sit apart from its package
(the log format below the viewers that read it, the log verbs above them).
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("protocol", "agents", "world", "zenform")

LAYERS: list[tuple[str, ...]] = [
    ("protocol",),  # the contract: keys, messages, events, the bus, sessions
    ("agents",),  # the law and the robot process
    ("world.libm",),  # CPU-independent elementwise functions, for every layer of the world
    ("world.scenario",),  # loading a scenario: specs, the file, faults, placement, the target
    ("world.model",),  # the pure model: transition, dynamics, sensing, links, metrics, sim
    ("world.node",),  # the world's processes: the world node, slots, inbox, schedule, relay
    ("world",),  # the facade users import from (world/__init__.py)
    ("zenform.args", "zenform.progress", "zenform.summary"),  # shared by the verbs
    ("zenform.roles.common",),  # every role's Zenoh options and one-line errors
    # the log format: reading it, and what a Foxglove scene shows
    ("zenform.logs.reader", "zenform.logs.multi", "zenform.logs.scene_content", "zenform.logs.foxglove",
     "zenform.logs.record_args", "zenform.logs.chunkwriter", "zenform.logs.mcaplog"),
    ("zenform.viz", "zenform.ros2"),  # the viewers and bridges over that format
    ("zenform.logs",),  # the recorder and the log verbs (info, plot, replay, resim, resume, export...)
    ("zenform.roles",),  # the roles' entry points: world, robot (what a forked robot runs), recorder, relay
    ("zenform.monitor", "zenform.secure", "zenform.study", "zenform.testing"),
    ("zenform.host", "zenform.bench"),  # processes on this host: launch, supervisors, chaos, soak, bench
    ("zenform.cli", "zenform.__main__", "zenform"),  # the command line, over everything
]

# Private names imported across modules that are known and awaited to go (none: `run` and
# `soak` share one launcher, and the world's pipe is the public `world_pipe.WorldProgress`).
KNOWN_PRIVATE: set[str] = set()


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


FILES = {_module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def _imports(module: str) -> list[tuple[str, list[str]]]:
    """(our module imported, names taken from it) for every import in `module`'s file."""
    path = FILES[module]
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out: list[tuple[str, list[str]]] = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] not in PACKAGES:
                continue
            taken = []
            for alias in node.names:
                if f"{target}.{alias.name}" in FILES:
                    out.append((f"{target}.{alias.name}", []))
                else:
                    taken.append(alias.name)
            if taken:
                out.append((target, taken))
        elif isinstance(node, ast.Import):
            out += [(a.name, []) for a in node.names if a.name.split(".")[0] in PACKAGES]
    return out


IMPORTS = {m: _imports(m) for m in FILES}
GRAPH = {m: {dep for dep, _ in imports} for m, imports in IMPORTS.items()}


def _layer(module: str) -> int:
    best, where = -1, -1
    for i, layer in enumerate(LAYERS):
        for entry in layer:
            if (module == entry or module.startswith(entry + ".")) and len(entry) > best:
                best, where = len(entry), i
    assert where >= 0, f"{module} is in no layer of LAYERS"
    return where


def test_every_import_names_a_module_that_exists():
    missing = [f"{m} imports {dep}" for m, deps in GRAPH.items() for dep in deps if dep not in FILES]
    assert missing == []


def test_every_package_is_in_a_declared_layer():
    packages = sorted(m for m, p in FILES.items() if p.name == "__init__.py")
    named = {entry for layer in LAYERS for entry in layer}
    assert [p for p in packages if p not in named and not any(p.startswith(e + ".") for e in named)] == []
    # every sub-package of the world and of zenform is named itself, so a new one gets a place
    assert [p for p in packages if p.count(".") == 1 and p not in named] == []


def _upward(graph: dict[str, set[str]]) -> list[str]:
    """Every import of a higher layer."""
    return [f"{m} (layer {_layer(m)}) imports {dep} (layer {_layer(dep)})"
            for m, deps in sorted(graph.items()) for dep in sorted(deps)
            if _layer(dep) > _layer(m)]


def _circle(graph: dict[str, set[str]]) -> list[str]:
    """The first import circle found by a depth-first walk, or []."""
    done: set[str] = set()

    def visit(m: str, path: tuple[str, ...]) -> list[str]:
        if m in path:
            return [*path[path.index(m):], m]
        if m in done:
            return []
        for dep in sorted(graph.get(m, ())):
            if found := visit(dep, (*path, m)):
                return found
        done.add(m)
        return []

    for m in sorted(graph):
        if found := visit(m, ()):
            return found
    return []


def test_lower_layers_never_import_higher_ones():
    assert _upward(GRAPH) == []


def test_no_import_circle_anywhere():
    assert _circle(GRAPH) == [], "import circle: " + " -> ".join(_circle(GRAPH))


def test_no_private_name_crosses_a_module():
    private = {f"{FILES[m].relative_to(ROOT)}: {name} from {dep}" for m, imports in IMPORTS.items()
               for dep, names in imports for name in names if name.startswith("_")}
    private |= {f"{FILES[m].relative_to(ROOT)}: module {dep}" for m, deps in GRAPH.items() for dep in deps
                if dep.rpartition(".")[2].startswith("_") and not dep.endswith("__main__")}
    assert private - KNOWN_PRIVATE == set()
    assert KNOWN_PRIVATE <= private, "a known private import is gone: delete it from KNOWN_PRIVATE"


def test_the_scenario_reader_and_specs_are_leaves():
    """toml_reader imports nothing of the world; specs only the fault plan's types, under TYPE_CHECKING."""
    assert [dep for dep in GRAPH["world.scenario.toml_reader"] if dep.startswith("world")] == []
    assert sorted(dep for dep in GRAPH["world.scenario.specs"] if dep.startswith("world")) == [
        "world.libm", "world.scenario.faultplan"]
    src = FILES["world.scenario.specs"].read_text(encoding="utf-8")
    assert "if TYPE_CHECKING:" in src and src.index("if TYPE_CHECKING:") < src.index("from .faultplan")


def test_the_checkers_see_a_lazy_circle_and_an_upward_import():
    """The two checks can fail: one lazy import of the world's processes from the scenario is
    both an upward import and, with the processes importing the model, a circle."""
    tree = ast.parse("def f():\n    from world.node import process\n")
    node = next(n for n in ast.walk(tree) if isinstance(n, ast.ImportFrom))
    assert f"{node.module}.{node.names[0].name}" in FILES  # read as an edge to the module
    graph = {m: set(deps) for m, deps in GRAPH.items()}
    graph["world.scenario.specs"].add("world.node.process")
    assert _upward(graph) == ["world.scenario.specs (layer 3) imports world.node.process (layer 5)"]
    circle = _circle(graph)
    assert circle[0] == circle[-1] and {"world.scenario.specs", "world.node.process"} <= set(circle)
