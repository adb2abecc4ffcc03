"""The refinement gain (paper §3.4): for every skill whose elite changed, the zero-shot
success of its first version and of its elite, with the same agent on the same worlds.

Both versions are fixed targets of one agent (a checkpoint's), each on the same
``episodes`` seeded worlds for at most ``max_steps`` steps (the learner's zero-shot
evaluation, :func:`~codesharp_learner.evaluator.zero_shot`); a success is the version's
success condition holding in its first attempt. The gain is the elite's rate minus the
first version's, each with its 95 % Wilson interval; over all refined skills, as the paper
reports it (§4: 24.30 % for the base versions, 41.02 % for the elites, +68.8 %), the mean
rate of the first versions, of the elites, and the relative gain between the two means.
"""

from typing import Any

from codesharp.config import RunConfig
from codesharp_orchestrator.analysis.comparison import refinement_means
from codesharp_orchestrator.history import ArchiveHistory, certified, embedding

KIND = "refinement"


def refinement_gain(
    config: RunConfig,
    key: str,
    agent,
    history: ArchiveHistory,
    seed: int,
    episodes: int | None = None,
    max_steps: int | None = None,
) -> dict[str, Any]:
    """``{"skills": [{"skill", "first_version", "elite_version", "first", "elite", "gain"}],
    "episodes", "max_steps", "seed"}`` and their means
    (:func:`~codesharp_orchestrator.analysis.comparison.refinement_means`) for ``agent`` (an AgentSnapshot)."""
    # deferred: JAX, Flax and Craftax load only when the analysis runs
    from codesharp_learner.evaluator import zero_shot
    from codesharp_learner.programs import Layout, ProgramCache

    episodes = episodes or config.learner.zero_shot_episodes
    max_steps = max_steps or config.learner.zero_shot_max_steps
    refined = history.refined()
    out: dict[str, Any] = {"skills": [], "episodes": episodes, "max_steps": max_steps, "seed": seed}
    if not refined:
        return {**out, **refinement_means([])}
    pairs = [(skill, certified(skill, first), certified(skill, elite)) for skill, first, elite in refined]
    extra = [(version, embedding(skill)) for skill, *versions in pairs for version in versions]
    programs = ProgramCache(config, key).get(Layout.of(agent.skills, agent.goals, extra))
    results = zero_shot(config, programs, agent, [version for version, _ in extra], seed, episodes, max_steps)
    for number, (skill, first, elite) in enumerate(pairs):
        before, after = results[2 * number], results[2 * number + 1]
        out["skills"].append(
            {
                "skill": skill["name"],
                "first_version": first.version,
                "elite_version": elite.version,
                "first": before.as_dict(),
                "elite": after.as_dict(),
                "gain": after.rate - before.rate,
            }
        )
    return {**out, **refinement_means(out["skills"])}
