"""The paper's evaluation (§3.2, Appendix B, C): four benchmarks of ordered milestones,
scored by the geometric mean of milestone success rates.

- :mod:`~codesharp.evaluation.benchmarks`: the benchmarks as milestone predicates on
  ``(prev, cur)`` Craftax states, with the descriptions the policy planner reads;
- :mod:`~codesharp.evaluation.scoring`: in-order milestone tracking (jittable), Wilson
  intervals and the benchmark score.
"""
