"""The paper's evaluation (§3.2, Appendix B, C): four benchmarks of ordered milestones,
scored by Table 1's formula over the milestone success rates.

- :mod:`~codesharp.evaluation.benchmarks`: the benchmarks as milestone predicates on
  ``(prev, cur)`` Craftax states (accomplishments and moves), with the descriptions the
  policy planner reads;
- :mod:`~codesharp.evaluation.scoring`: in-order milestone tracking (jittable), Wilson
  intervals and the benchmark results;
- :mod:`~codesharp.evaluation.score`: the score itself (pure Python, for the archive too).
"""
