"""Pure graph logic over the skill DAG: cycle checks and skill complexity (paper §3.3).

The graph maps each skill to the ordered prerequisites of its elite version (one entry per
condition, so a prerequisite named by two conditions appears twice).
"""

from collections.abc import Mapping, Sequence

Graph = Mapping[str, Sequence[str]]


def find_cycle(graph: Graph, start: str | None = None) -> list[str] | None:
    """A cycle as a path ``[a, b, ..., a]`` if the graph has one, else None.

    The search begins at ``start`` when given, so a cycle through it is reported from it.
    Iterative depth-first search, so deep archives cannot exhaust the recursion limit.
    """
    white, grey, black = 0, 1, 2
    colour = dict.fromkeys(graph, white)
    roots = [start, *graph] if start in graph else list(graph)
    for root in roots:
        if colour[root] != white:
            continue
        stack: list[tuple[str, int]] = [(root, 0)]
        path = [root]
        colour[root] = grey
        while stack:
            node, next_child = stack[-1]
            children = graph.get(node, ())
            if next_child == len(children):
                stack.pop()
                path.pop()
                colour[node] = black
                continue
            stack[-1] = (node, next_child + 1)
            child = children[next_child]
            state = colour.get(child, black)  # unknown nodes are leaves
            if state == grey:
                return path[path.index(child) :] + [child]
            if state == white:
                colour[child] = grey
                stack.append((child, 0))
                path.append(child)
    return None


def cycle_through(graph: Graph, skill: str, prerequisites: Sequence[str]) -> list[str] | None:
    """The cycle that giving ``skill`` these prerequisites would close, or None."""
    candidate = dict(graph)
    candidate[skill] = list(prerequisites)
    return find_cycle(candidate, start=skill)


def complexities(graph: Graph) -> dict[str, int]:
    """C(σ) = 1 + Σ_i C(u_i) over each skill's prerequisites (paper §3.3), each distinct
    prerequisite counted once: a skill whose 32 conditions all name the same prerequisite
    is no more complex than one that names it once.

    The graph must be acyclic (the archive refuses writes that would close a cycle).
    """
    order = _topological_order(graph)
    result: dict[str, int] = {}
    for node in order:
        result[node] = 1 + sum(result.get(p, 1) for p in dict.fromkeys(graph.get(node, ())))
    return result


def _topological_order(graph: Graph) -> list[str]:
    """Prerequisites before dependents (Kahn's algorithm); raises ValueError on a cycle."""
    dependents: dict[str, list[str]] = {node: [] for node in graph}
    missing = {node: 0 for node in graph}
    for node, prerequisites in graph.items():
        for p in set(prerequisites):
            if p in graph:
                dependents[p].append(node)
                missing[node] += 1
    ready = [node for node, count in missing.items() if count == 0]
    order: list[str] = []
    while ready:
        node = ready.pop()
        order.append(node)
        for dependent in dependents[node]:
            missing[dependent] -= 1
            if missing[dependent] == 0:
                ready.append(dependent)
    if len(order) != len(graph):
        cycle = find_cycle(graph)
        raise ValueError(f"prerequisite cycle: {' -> '.join(cycle or [])}")
    return order
