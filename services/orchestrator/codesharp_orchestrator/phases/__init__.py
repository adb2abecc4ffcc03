"""The phases of paper Algorithm 1, a module each, over what they share
(:class:`~codesharp_orchestrator.phases.state.LoopState`):

- :mod:`.archive_view`: what the FMs and the programs read of the archive (the context, the
  vetted elite versions and their goal embeddings), and the seed skills;
- :mod:`.discovery`: proposals -> implementations -> sandbox -> judge -> repairs, then
  learnability on the evaluators and insertion into the archive;
- :mod:`.refinement`: a skill drawn with P ∝ 1 - ρ, its mutations, the zero-shot
  comparison and the promotion of a strictly better one;
- :mod:`.training`: the iteration's program compiled on the evaluators, the training epoch
  on the learner (hot swap, restarts), compile reports, quarantine of broken or farming skills;
- :mod:`.benchmarking`: the agent after an epoch on the configured benchmarks (paper §3.2).

:mod:`codesharp_orchestrator.loop` runs the iterations over them.
"""
