"""The DAG kernels against plain references on random and hand-built graphs."""

import itertools
import random

import pytest

from codesharp_archive.graph import complexities, cycle_through, find_cycle


def reference_complexity(graph, node, seen=()):
    """C(σ) = 1 + the sum over its distinct prerequisites, recursively."""
    assert node not in seen, "cycle"
    return 1 + sum(reference_complexity(graph, p, (*seen, node)) for p in set(graph.get(node, ())))


def reference_has_cycle(graph):
    def reaches(start, target, visited):
        for p in graph.get(start, ()):
            if p == target or (p not in visited and reaches(p, target, visited | {p})):
                return True
        return False

    return any(reaches(n, n, set()) for n in graph)


def random_dag(rng, size):
    names = [f"S{i}" for i in range(size)]
    return {n: [rng.choice(names[:i]) for _ in range(rng.randint(0, min(i, 4)))] for i, n in enumerate(names)}


@pytest.mark.parametrize("seed", range(30))
def test_random_dags_match_the_reference(seed):
    rng = random.Random(seed)
    graph = random_dag(rng, rng.randint(1, 25))
    assert find_cycle(graph) is None
    got = complexities(graph)
    assert got == {n: reference_complexity(graph, n) for n in graph}


@pytest.mark.parametrize("seed", range(30))
def test_random_edges_detect_cycles_like_the_reference(seed):
    rng = random.Random(seed)
    graph = random_dag(rng, rng.randint(2, 15))
    a, b = rng.sample(sorted(graph), 2)
    graph[a] = [*graph[a], b]
    cycle = find_cycle(graph)
    assert (cycle is not None) == reference_has_cycle(graph)
    if cycle:
        assert cycle[0] == cycle[-1]
        assert all(nxt in graph[cur] for cur, nxt in itertools.pairwise(cycle))


def test_hand_built_cases():
    assert find_cycle({"A": ["A"]}) == ["A", "A"]
    assert cycle_through({"A": [], "B": ["A"]}, "A", ["B"]) == ["A", "B", "A"]
    assert cycle_through({"A": [], "B": ["A"]}, "B", ["A", "A"]) is None
    assert complexities({"A": [], "B": ["A", "A"]}) == {"A": 1, "B": 2}  # a prerequisite counts once
    chain = {f"S{i}": ([f"S{i - 1}"] if i else []) for i in range(5000)}  # deeper than any recursion limit
    assert find_cycle(chain) is None and complexities(chain)["S4999"] == 5000
    with pytest.raises(ValueError, match="cycle"):
        complexities({"A": ["B"], "B": ["A"]})
