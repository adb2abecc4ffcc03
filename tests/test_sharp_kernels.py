"""Archive kernels against plain-Python references (Eqs. 2-4, Algorithm 2)."""

import math
import random

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import enable_jax_cache

from codesharp.sharp import kernels

enable_jax_cache()


def ref_active(conds, prereq, has_cond, target):
    """Eq. 2 step by step, with cycle detection by visited set."""
    seen, node = [], target
    while node not in seen:
        seen.append(node)
        nxt = node
        for i in range(len(conds[node])):
            if has_cond[node][i] and not conds[node][i]:
                nxt = prereq[node][i]
                break
        if nxt == node:
            return node, False
        node = nxt
    return node, True  # came back to a visited skill


def random_case(rng, k, m, acyclic):
    has_cond = [[j < rng.randint(0, m) for j in range(m)] for _ in range(k)]
    prereq = [
        [(rng.randrange(0, i) if acyclic and i else rng.randrange(0, k)) if has_cond[i][j] else i for j in range(m)]
        for i in range(k)
    ]
    conds = [[(rng.random() < 0.6) if has_cond[i][j] else True for j in range(m)] for i in range(k)]
    return conds, prereq, has_cond


def run_kernel(conds, prereq, target, depth):
    step = kernels.next_skill(jnp.array(conds), jnp.array(prereq, dtype=jnp.int32))
    active, cycle = kernels.traverse(step, jnp.int32(target), depth)
    return int(active), bool(cycle)


@pytest.mark.parametrize("seed", range(40))
def test_traversal_matches_reference_on_random_archives(seed):
    rng = random.Random(seed)
    k, m = rng.randint(1, 30), rng.randint(1, 6)
    acyclic = seed % 2 == 0
    conds, prereq, has_cond = random_case(rng, k, m, acyclic)
    for target in range(k):
        expected, expected_cycle = ref_active(conds, prereq, has_cond, target)
        active, cycle = run_kernel(conds, prereq, target, depth=k)
        assert cycle == expected_cycle
        if not cycle:
            assert active == expected


def test_hand_built_cases():
    # No conditions: a skill is its own fixed point.
    assert run_kernel([[True]], [[0]], 0, 1) == (0, False)
    # A self-prerequisite with an unmet condition maps the skill to itself: a fixed point
    # of Eq. 2, so no endless loop (the compiler rejects such skills anyway).
    assert run_kernel([[False]], [[0]], 0, 1) == (0, False)
    # Two-skill cycle.
    assert run_kernel([[False], [False]], [[1], [0]], 0, 2)[1] is True
    # The first unmet condition wins, not any unmet one.
    conds = [[True, False, False], [True, True, True], [True, True, True]]
    assert run_kernel(conds, [[0, 1, 2], [1, 1, 1], [2, 2, 2]], 0, 3) == (1, False)
    # A chain deeper than 8: 20 skills, each needing the previous one.
    chain_conds = [[False]] + [[False]] * 19
    chain = [[0]] + [[i - 1] for i in range(1, 20)]
    chain_conds[0] = [True]
    assert run_kernel(chain_conds, chain, 19, 19) == (0, False)
    # A depth that is too short stops early; the compiler always passes enough.
    assert run_kernel(chain_conds, chain, 19, 5)[0] == 14


def test_traversal_vmaps_over_environments():
    conds = jnp.stack([jnp.array([[True], [False]]), jnp.array([[True], [True]])])  # [env, K=2, M=1]
    prereq = jnp.array([[0], [0]], dtype=jnp.int32)
    fn = jax.vmap(lambda c: kernels.traverse(kernels.next_skill(c, prereq), jnp.int32(1), 2))
    active, cycle = fn(conds)
    assert active.tolist() == [0, 1] and cycle.tolist() == [False, False]


def test_adaptive_scale_is_eq_4():
    rho = jnp.array([0.0, 0.05, 0.1, 0.5, 1.0])
    assert np.allclose(kernels.adaptive_scale(rho), [10.0, 10.0, 10.0, 2.0, 1.0])


def ref_log_b(conds, has_cond, prereq, rho, eps):
    k = len(conds)
    n = np.zeros((k, k), bool)
    for j in range(k):
        for i in range(len(conds[j])):
            if has_cond[j][i] and conds[j][i]:
                n[j, prereq[j][i]] = True
    return -np.array([sum(math.log(rho[c] + eps) for c in range(k) if n[j, c]) for j in range(k)]), n


@pytest.mark.parametrize("seed", range(20))
def test_base_weights_and_satisfied_matrix_match_eq_3(seed):
    rng = random.Random(seed)
    k, m = rng.randint(1, 12), rng.randint(1, 5)
    conds, prereq, has_cond = random_case(rng, k, m, acyclic=False)
    for j in range(k):  # repeat a prerequisite within a skill so N must count it once
        if m > 1 and has_cond[j][0] and has_cond[j][1]:
            prereq[j][1] = prereq[j][0]
    rho = [rng.random() for _ in range(k)]
    expected, n = ref_log_b(conds, has_cond, prereq, rho, 0.01)
    p, hc = np.array(prereq, np.int32), np.array(has_cond)
    same = (p[:, :, None] == p[:, None, :]) & hc[:, :, None] & hc[:, None, :]
    first = hc & ~np.any(same & np.tril(np.ones((m, m), bool), -1)[None], axis=-1)
    got = kernels.log_base_weights(
        jnp.array(conds), jnp.array(hc), jnp.array(p), jnp.array(first), jnp.array(same), jnp.array(rho), 0.01
    )
    assert np.allclose(got, expected, atol=1e-5)
    assert (np.asarray(kernels.satisfied_matrix(jnp.array(conds), jnp.array(hc), jnp.array(p))) == n).all()


def test_target_probabilities_keep_the_top_k_eligible():
    log_w = jnp.log(jnp.array([1.0, 8.0, 4.0, 2.0, 16.0]))
    eligible = jnp.array([True, True, True, True, False])  # skill 4 already succeeded: filtered out
    probs = np.asarray(kernels.target_probabilities(log_w, eligible, top_k=2))
    assert np.allclose(probs, [0, 8 / 12, 4 / 12, 0, 0])
    none = np.asarray(kernels.target_probabilities(log_w, jnp.zeros(5, bool), top_k=2))
    assert np.allclose(none, 0.2)


def test_sample_index_follows_the_distribution():
    probs = jnp.array([0.1, 0.0, 0.6, 0.3])
    u = jax.random.uniform(jax.random.PRNGKey(0), (20000,))
    counts = np.bincount(np.asarray(jax.vmap(kernels.sample_index, in_axes=(0, None))(u, probs)), minlength=4) / 20000
    assert counts[1] == 0 and np.allclose(counts, probs, atol=0.02)
