"""The house: no import circle among our modules (function-local imports counted), and the
user commands never import one another (issue 50)."""

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ROOTS = [REPO / "shared", *(REPO / "services").iterdir()]
COMMANDS = ("run", "eval", "baseline", "ablate", "report")


def _modules() -> dict[str, Path]:
    found = {}
    for root in ROOTS:
        for path in root.rglob("*.py"):
            parts = path.relative_to(root).with_suffix("").parts
            found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


def _imports(path: Path, modules: dict[str, Path]) -> set[str]:
    """Our modules that ``path`` imports anywhere in it (a name imported from a package
    counts as the module of that name when there is one)."""
    named = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            named |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            named |= {node.module} | {f"{node.module}.{alias.name}" for alias in node.names}
    return {name for name in named if name in modules}


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(path, modules) - {name} for name, path in modules.items()}


def _circle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle, or None."""
    state: dict[str, int] = {}

    def visit(node, stack):
        state[node] = 1
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt) :] + [nxt]
            if nxt not in state and (found := visit(nxt, [*stack, nxt])):
                return found
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state and (found := visit(start, [start])):
            return found
    return None


def test_no_module_imports_itself_back_through_others():
    graph = _graph()
    assert len(graph) > 120  # every service and the shared library were read
    circle = _circle(graph)
    assert circle is None, " -> ".join(circle)


def test_a_circle_is_found_where_there_is_one():
    assert _circle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert _circle({"a": {"b"}, "b": set()}) is None


def test_the_commands_import_no_other_command():
    graph = _graph()
    commands = {f"codesharp_orchestrator.commands.{name}" for name in COMMANDS}
    assert commands <= set(graph)
    for command in commands:
        assert not graph[command] & (commands - {command}), f"{command} imports {graph[command] & commands}"


def test_the_ablations_are_the_variants_an_evaluation_record_names():
    from codesharp.schemas.evaluations import ABLATION_VARIANTS
    from codesharp_orchestrator.commands.ablate import VARIANTS

    assert tuple(VARIANTS) == ABLATION_VARIANTS


# Names several modules share because each plays one role in parallel places: the archive's
# client and schemas, each service's command line and benchmark, the archive's crud and
# routes layers of one resource.
PARALLEL_ROLES = {"archive", "bench", "cli", "records", "skills"}


def test_no_two_modules_share_a_name_unless_they_play_one_role_in_parallel():
    stems: dict[str, list[str]] = {}
    for name, path in _modules().items():
        if path.name != "__init__.py" and "migrations" not in path.parts:
            stems.setdefault(path.stem, []).append(name)
    shared = {stem for stem, names in stems.items() if len(names) > 1}
    assert shared <= PARALLEL_ROLES, {stem: stems[stem] for stem in shared - PARALLEL_ROLES}
