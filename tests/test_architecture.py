"""The package's shape: imports run one way (no cycle, counting imports inside functions too)."""

from __future__ import annotations

import ast
from pathlib import Path

import jaxuam

ROOT = Path(jaxuam.__file__).parent


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, known: set[str]) -> set[str]:
    """Every jaxuam module ``path`` imports, at module level or inside a function."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        else:
            continue
        out |= {n for n in names if n in known}
    return out


def import_graph() -> dict[str, set[str]]:
    """Module -> the jaxuam modules it imports (a package's ``__init__`` is the package)."""
    files = {_module_name(p): p for p in ROOT.rglob("*.py")}
    graph = {m: _imports(p, set(files)) - {m} for m, p in files.items()}
    # Importing a.b.c runs a and a.b first: a submodule edge that only reaches up to its own
    # package's __init__ is how Python loads it, not a dependency of the code.
    return {m: {t for t in ts if not m.startswith(t + ".")} for m, ts in graph.items()}


def _find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for t in sorted(graph.get(m, ())):
            if state.get(t) == 1:
                return stack[stack.index(t):] + [t]
            if t not in state and (found := visit(t)):
                return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return None


def test_the_import_graph_has_no_cycle():
    graph = import_graph()
    assert "jaxuam.config" in graph and "jaxuam.airspace.stages" in graph
    cycle = _find_cycle(graph)
    assert cycle is None, " -> ".join(cycle)


def test_the_cycle_finder_finds_one():
    assert _find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _find_cycle({"a": {"b"}, "b": set()}) is None


def test_config_and_layouts_import_nothing_of_the_simulator():
    graph = import_graph()
    assert graph["jaxuam.registry"] == set()
    assert graph["jaxuam.layouts"] == {"jaxuam.registry"}
    assert graph["jaxuam.config"] == {"jaxuam.layouts"}


LAYERS = (
    {"registry", "layouts", "config", "errors", "host"},
    {"airspace", "agents"},
    {"runtime"},
    {"maps"},
    {"control"},
    {"evaluation"},
    {"render"},
    {"plots"},
    {"sweep", "training"},
    {"replay", "demo", "gym_env", "reference"},
    {"jaxuam"},
)
"""The house from the bottom up, by top-level module or package: a module imports only from its
own layer or below (``jaxuam`` is the package's ``__init__``, which the commands enter by)."""


def _layer(module: str) -> int:
    """The index in ``LAYERS`` of ``module``'s top-level part."""
    parts = module.split(".")
    top = parts[1] if len(parts) > 1 else parts[0]
    found = [i for i, layer in enumerate(LAYERS) if top in layer]
    assert found, f"{module}: add its top-level part to LAYERS"
    return found[0]


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    """Every edge of ``graph`` from a module to one of a higher layer."""
    return sorted(f"{m} -> {t}" for m, ts in graph.items() for t in ts if _layer(t) > _layer(m))


def test_every_import_runs_down_the_layers():
    graph = import_graph()
    assert upward_imports(graph) == []


def test_an_upward_import_is_found():
    graph = {"jaxuam.runtime.cli": {"jaxuam.maps.geojson"}, "jaxuam.maps.geojson": {"jaxuam.config"}}
    assert upward_imports(graph) == ["jaxuam.runtime.cli -> jaxuam.maps.geojson"]


def test_every_user_error_is_one_line_and_exit_2():
    from jaxuam.errors import UserError
    from jaxuam.maps import MapError
    from jaxuam.runtime.cli import InputError, main_wrapper
    from jaxuam.runtime.distributed import JoinError
    from jaxuam.runtime.folder import FolderError
    from jaxuam.runtime.runio import RunError
    from jaxuam.runtime.sizing import TooLargeError

    for kind in (InputError, FolderError, RunError, TooLargeError, JoinError):
        assert issubclass(kind, UserError)

        def fail(kind=kind):
            raise kind("bad")
        assert main_wrapper("prog", fail) == 2
    assert issubclass(MapError, UserError)


MAX_FUNCTION_LINES = 60
"""The style's limit: a function short enough to read at once."""


def test_no_function_is_longer_than_the_limit():
    long = []
    for path in ROOT.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_FUNCTION_LINES:
                    long.append(f"{_module_name(path)}.{node.name}: {lines} lines")
    assert not long, long
