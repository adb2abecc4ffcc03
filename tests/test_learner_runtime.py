"""The long-running learner on real Craftax: exact checkpoint restore, archive hot swap,
TensorBoard logs, certified code only, and its evaluations."""

import contextlib

import jax
import numpy as np
import pytest
from learner_setup import KEY, certified, certified_seed, tiny_run_config
from tensorboard_events import tensorboard_tags

pytestmark = pytest.mark.slow


def leaves_equal(a, b) -> bool:
    return all(
        np.array_equal(np.asarray(x), np.asarray(y))
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
    )


def goals(count: int) -> np.ndarray:
    return np.eye(count, 384, dtype=np.float32)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A learner on FindTree+MineWood after one chunk of updates (checkpointed)."""
    from codesharp_learner.learner import Learner

    run_dir = tmp_path_factory.mktemp("run")
    learner = Learner(tiny_run_config(), run_dir, KEY, seed=3)
    assert learner.set_archive(certified("FindTree", "MineWood"), goals(2))
    assert not learner.set_archive(certified("FindTree", "MineWood"), goals(2))  # same archive: no swap
    summary = learner.train(2)
    assert summary.updates == 2 and summary.env_steps == 2 * 8 * 8 and summary.sps > 0
    assert learner.checkpoints.latest() == 2
    yield learner
    learner.close()


def test_restore_is_exact_and_training_continues_identically(trained):
    from codesharp_learner.learner import Learner

    again = Learner(tiny_run_config(), trained.run_dir, KEY, seed=99)
    assert again.restore() == 2
    assert again.skills == trained.skills and again.updates == 2
    assert leaves_equal(again.state, trained.state)  # params, optimiser, env, memory, rho, RNG, step
    trained.train(2)
    again.train(2)
    assert leaves_equal(again.state.params, trained.state.params) and leaves_equal(again.state.rng, trained.state.rng)
    again.close()


def test_restore_never_runs_skills_that_do_not_load_and_passes_over_unreadable_checkpoints(trained, tmp_path):
    import shutil

    from codesharp_learner.learner import Learner

    other = Learner(tiny_run_config(), trained.run_dir, "another-key-of-sufficient-length")
    assert other.restore() == trained.checkpoints.latest()  # certified under another key: nothing of it loads
    assert [(s.index, s.name) for s in other.skills] == [(s.index, s.name) for s in trained.skills]
    assert all("Stands in" in s.code for s in other.skills) and len(other.restore_problems) == len(trained.skills)
    assert "no valid acceptance certificate" in other.restore_problems[0]
    assert leaves_equal(other.state.params, trained.state.params)  # the agent itself is kept
    other.close()
    shutil.copytree(trained.run_dir / "checkpoints", tmp_path / "checkpoints")
    steps = sorted(int(p.name) for p in (tmp_path / "checkpoints").iterdir() if p.name.isdigit())
    for part in (tmp_path / "checkpoints" / str(steps[-1]) / "state").rglob("*"):
        if part.is_file():
            part.write_bytes(b"\0garbage")
    damaged = Learner(tiny_run_config(), tmp_path, KEY)
    assert damaged.restore() == steps[-2] and damaged.updates == steps[-2]
    assert damaged.restore_problems[0].startswith(f"checkpoint {steps[-1]} could not be restored")
    damaged.close()


def test_hot_swap_keeps_parameters_optimiser_memory_and_worlds(trained):
    before = jax.tree.map(np.asarray, trained.state)
    rho_before = trained.success_rates()
    bigger = certified("FindTree", "MineWood", "PlaceCraftingTable")
    assert [s.index for s in bigger[:2]] == [s.index for s in trained.skills]
    assert trained.set_archive(bigger, goals(3))
    after = trained.state
    for part in ("params", "opt_state", "memory", "memory_valid", "obs", "starts", "step"):
        assert leaves_equal(getattr(after, part), getattr(before, part)), part
    assert leaves_equal(after.env_state.env_state, before.env_state.env_state)
    assert np.array_equal(after.env_state.episode_steps, before.env_state.episode_steps)
    assert np.array_equal(after.env_state.target, before.env_state.target)  # old targets keep their skill
    assert np.array_equal(after.rho_attempts[:2], before.rho_attempts[:2]) and float(after.rho_attempts[2]) == 0
    rates = trained.success_rates()
    assert rates["FindTree"] == rho_before["FindTree"] and rates["PlaceCraftingTable"] == pytest.approx(0.1)
    trained.train(2)
    assert int(trained.state.step) == int(before.step) + 2 and int(trained.state.env_state.target.max()) <= 2
    # Back to the smaller archive: targets on the dropped skill are redrawn among the remaining ones.
    assert trained.set_archive(certified("FindTree", "MineWood"), goals(2))
    assert int(trained.state.env_state.target.max()) <= 1
    trained.train(2)


def test_evaluations(trained):
    from codesharp.schemas.archive import Learnability, MeasuredRate
    from codesharp_learner.evaluator import AgentSnapshot, learnability, measurement_seed, prepare, zero_shot
    from codesharp_learner.programs import Layout, ProgramCache

    wood = trained.skills[1]
    first, again = trained.zero_shot([wood], seed=5), trained.zero_shot([wood], seed=5)
    assert first == again and first[0].trials == 8 and 0 <= first[0].low <= first[0].rate <= first[0].high <= 1
    table = certified("FindTree", "MineWood", "PlaceCraftingTable")[2]
    lake = certified_seed("FindLake", index=3)
    goals = np.eye(2, 384, 2, dtype=np.float32)
    results = trained.learnability([table, lake], goals, seed=1)
    config, learner = trained.config, trained.config.learner
    updates = config.updates_for_episodes(learner.learnability_episodes)
    for r in results:
        assert isinstance(r, Learnability) and r.horizon == learner.learnability_timeout
        assert r.before.trials == r.after.trials == learner.learnability_measure_episodes
        assert r.while_training.trials >= config.env.num_envs  # every environment attempted it in training
        assert r.training_steps == updates * config.ppo.rollout * config.env.num_envs and r.measurement_steps > 0
        assert r.accepted == (r.after.rate > learner.tau_learn or r.after.low > r.before.high)
    # "before" is the agent's own rate on the measurement worlds: its zero-shot rate there.
    programs = trained.cache.get(Layout.of(trained.skills, trained.goals, list(zip([table, lake], goals, strict=True))))
    for candidate, r in zip([table, lake], results, strict=True):
        (measured,) = zero_shot(
            config,
            programs,
            trained.snapshot(),
            [candidate],
            measurement_seed(1),
            learner.learnability_measure_episodes,
            learner.learnability_timeout,
        )
        assert r.before == MeasuredRate(**measured.as_dict())
    with pytest.raises(ValueError, match="not in this layout"):
        trained.zero_shot([table], seed=5)

    # Compiled ahead for an agent of the same shapes (here: all-zero parameters), then run
    # on this one: the prepared program is the one used, and it gives the same rates.
    agent = trained.snapshot()
    like = AgentSnapshot(
        jax.tree.map(np.zeros_like, agent.params),
        jax.tree.map(np.zeros_like, agent.opt_state),
        agent.skills,
        agent.goals,
    )
    programs = ProgramCache(trained.config, KEY).get(
        Layout.of(agent.skills, agent.goals, [(table, goals[0]), (lake, goals[1])])
    )
    prepare(trained.config, programs, like)
    compiled = programs.collect.executables()
    assert len(compiled) == 6  # the layout's evaluation and the five shared programs, once each
    assert learnability(trained.config, programs, agent, [table, lake], 1) == results
    # Each candidate has a copy of its own: learned alone, a candidate's rate is the same.
    assert learnability(trained.config, programs, agent, [lake], 1) == results[1:]
    assert programs.collect.executables() == compiled  # nothing compiled at evaluation time


def test_accepting_candidates_in_the_layout_swaps_without_compiling(trained):
    from codesharp_learner.programs import Layout

    table = certified("FindTree", "MineWood", "PlaceCraftingTable")[2]
    archive, extra = trained.skills, [(table, np.eye(1, 384, 2, dtype=np.float32)[0])]
    layout = Layout.of(archive, trained.goals, extra)
    trained.set_archive(archive, trained.goals, layout)
    trained.train(1)
    programs, compiled = trained.programs, trained.programs.collect.executables()
    measured = {(table.index, table.certificate): (3, 4)}  # its learnability test: 3 of 4 attempts
    before = trained.success_rates()
    goals = np.concatenate([trained.goals, extra[0][1][None]])
    assert trained.set_archive(archive + (table,), goals, layout, measured)
    assert trained.programs is programs and trained.selected == (0, 1, 2)
    rates = trained.success_rates()  # the new skill starts at its measured rate, the others keep theirs
    assert rates["PlaceCraftingTable"] == pytest.approx(0.75, abs=1e-6)
    assert {k: rates[k] for k in before} == pytest.approx(before)
    trained.train(1)
    assert programs.collect.executables() == compiled and "PlaceCraftingTable" in trained.success_rates()
    assert int(np.asarray(trained.state.env_state.target).max()) <= 2
    trained_rates = trained.success_rates()
    assert not trained.set_archive(archive + (table,), goals, layout, measured)  # a retried epoch start
    assert trained.success_rates() == trained_rates  # trained counts are never replaced by the measured ones


def test_tensorboard_has_losses_entropy_sps_learning_rate_and_rho(trained):
    tags = tensorboard_tags(trained.run_dir / "tensorboard")
    assert {
        "loss/total",
        "loss/policy",
        "loss/value",
        "entropy",
        "sps",
        "learning_rate",
        "rho/FindTree",
        "rho/MineWood",
    } <= tags


def test_the_three_ablations_train_end_to_end(tmp_path):
    """No OE + No SR + No OS (paper Appendix E) through the learner: episodes end with each
    attempt, targets are uniform, rewards unscaled, and ρ is still estimated."""
    import dataclasses

    from codesharp_learner.learner import Learner

    config = tiny_run_config(tensorboard=False)
    config = dataclasses.replace(
        config,
        env=dataclasses.replace(
            config.env,
            open_ended=False,
            reward_scaling=False,
            opportunistic_sampling=False,
            target_timeout=4,
            max_resets_per_step=8,
        ),
    )
    learner = Learner(config, tmp_path, KEY)
    learner.set_archive(certified("FindTree", "MineWood"), goals(2))
    learner.train(2)
    assert float(np.sum(learner.state.rho_attempts)) >= 8  # every environment ended attempts
    assert int(np.max(learner.state.env_state.episode_steps)) <= 4  # an episode is one attempt
    learner.close()


def test_training_runs_exactly_the_updates_asked_and_checkpoints_on_its_multiples(tmp_path):
    """An epoch is the updates it needs, not rounded up to whole chunks of metric reads."""
    from codesharp_learner.learner import Learner

    learner = Learner(tiny_run_config(tensorboard=False), tmp_path, KEY)  # chunk = checkpoint_every = 2
    learner.set_archive(certified("FindTree", "MineWood"), goals(2))
    assert learner.train(3).updates == 3 and learner.updates == 3
    assert sorted(learner.checkpoints.steps()) == [2]
    assert learner.train(2).updates == 5 and sorted(learner.checkpoints.steps()) == [2, 4]
    learner.close()


def test_non_finite_rewards_are_zeroed_counted_and_reported(tmp_path):
    """A reward that turns NaN in training (past what the sandbox saw) counts as 0, is
    counted per skill and reported; PPO stays finite."""
    from codesharp.learner_reports import BrokenReward
    from codesharp.sharp.certified import certify_trusted
    from codesharp.sharp.library import library_by_name
    from codesharp_learner.learner import Learner

    code = (
        library_by_name()["FindCow"]
        .to_code(1, {})
        .replace(
            "reward = jnp.where(success, self.assigned_reward, 0.0)",
            "reward = jnp.where(success, 1.0, 0.0) + 0.0 / (cur.player_health - cur.player_health)",
        )
    )
    poisoned = certify_trusted(1, "Poisoned", code, KEY)
    learner = Learner(tiny_run_config(tensorboard=False), tmp_path, KEY)
    learner.set_archive((certified("FindTree")[0], poisoned), goals(2))
    summary = learner.train(2)
    assert summary.invalid_rewards == {"Poisoned": BrokenReward(version=1, count=2 * 8 * 8)}
    assert np.isfinite(summary.loss) and all(
        np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(learner.state.params)
    )
    learner.close()


@contextlib.contextmanager
def archive_of(skills, tmp_path):
    """(the URL of a live archive (SQLite) holding ``skills``, a client of it)."""
    from conftest import TOKEN, live_archive

    from codesharp.clients.archive import ArchiveClient
    from codesharp.schemas import archive as s
    from codesharp_archive.migrate import upgrade

    db = f"sqlite:///{tmp_path / 'archive.db'}"
    upgrade(db)
    with live_archive(db) as server, ArchiveClient(server.url, TOKEN) as client:
        for skill in skills:
            client.create_skill(
                s.SkillCreate(
                    name=skill.name,
                    category="Test",
                    index=skill.index,
                    version=s.VersionCreate(
                        code=skill.code,
                        certificate=skill.certificate,
                        artifact=skill.artifact,
                        success_condition="test",
                    ),
                )
            )
        yield server.url, client


def test_the_checkpoints_of_evaluation_iterations_are_kept(tmp_path):
    """Beside the last ``keep_checkpoints``, every ``eval_every``-th epoch's checkpoint stays
    (what the scores over a run are recomputed from)."""
    import dataclasses

    from codesharp.config import EvalConfig
    from codesharp_learner.learner import Learner

    config = dataclasses.replace(tiny_run_config(keep_checkpoints=1), evaluation=EvalConfig(eval_every=2))
    skills = certified("FindTree", "MineWood")
    with archive_of(skills, tmp_path) as (_, client):
        learner = Learner(config, tmp_path / "run", KEY)
        learner.set_archive(skills, goals(2))
        for iteration in range(1, 5):
            learner.train_epoch(2 * iteration, iteration, client)
        assert learner.checkpoints.steps() == [4, 8] and learner.checkpoints.kept() == [4, 8]
        learner.close()


def test_a_learner_that_dies_between_its_checkpoint_and_its_report_duplicates_nothing(tmp_path):
    """The learner saved the epoch's checkpoint and died before recording it: Ray restarts
    it from that checkpoint and the orchestrator calls the epoch again (and once more, as
    if that answer were lost too). Nothing is trained twice, recorded twice or lost."""
    from codesharp_learner.learner import Learner

    skills = certified("FindTree", "MineWood")
    with archive_of(skills, tmp_path) as (_, client):
        first = Learner(tiny_run_config(), tmp_path / "run", KEY, seed=1)
        first.set_archive(skills, goals(2))
        until = first.updates + 2
        first.train(until - first.updates)
        first.report_success_rates(client)
        first.save()  # ... and dies: the checkpoint is on disk, the archive has no record of it
        first.close()
        again = Learner(tiny_run_config(), tmp_path / "run", KEY, seed=1)
        assert again.restore() == until
        assert not again.set_archive(skills, goals(2))  # what the orchestrator sends first: the same archive
        for _ in range(2):
            summary = again.train_epoch(until, iteration=1, client=client)
        assert again.updates == until and summary.updates == until
        checkpoints = client.list_checkpoints().items
        assert [(c.step, c.metadata["iteration"]) for c in checkpoints] == [(again.env_steps, 1)]
        for skill in skills:
            assert len(client.list_success_rates(skill.name).items) == 1
        again.close()


def test_learnability_accepts_on_the_rate_after_training_or_on_significant_progress():
    import dataclasses

    from codesharp.schemas.archive import LearnabilityRule
    from codesharp_learner.evaluator import RateResult, accepts

    config = tiny_run_config()  # tau_learn 0.05
    none, two, ten = RateResult.of(0, 64), RateResult.of(2, 64), RateResult.of(10, 64)
    assert accepts(config, none, ten) == LearnabilityRule.rate
    assert accepts(config, ten, ten) == LearnabilityRule.rate  # learnt already: the rate decides, not the gain
    assert accepts(config, none, two) is None  # 3 % after training, within the noise of 0 before
    strict = dataclasses.replace(config, learner=dataclasses.replace(config.learner, tau_learn=0.5))
    assert accepts(strict, none, RateResult.of(20, 64)) == LearnabilityRule.progress  # 31 %, far above 0
    assert accepts(strict, RateResult.of(15, 64), RateResult.of(20, 64)) is None  # within the noise


def farming_skill():
    """A skill whose success holds as time passes (the sandbox refuses it; certified here
    by hand, as farming the sandbox's samples did not show)."""
    from sandbox_cases import skill

    from codesharp.sharp.certified import certify_trusted

    return certify_trusted(40, "Farm", skill(success="cur.timestep > prev.timestep"), KEY)


def test_a_skill_that_succeeds_on_the_first_step_of_its_attempts_is_reported_and_quarantined(tmp_path):
    """Training counts each version's attempts begun with its success not holding and
    those of them that succeed on their first step; a skill whose attempts nearly all
    succeed at once is reported as farming, over checkpoints too, and the loop quarantines
    it in the archive. FindTree, whose success often holds where an attempt begins (a
    tree near the spawn), is not."""
    import asyncio
    import dataclasses

    from conftest import TOKEN

    from codesharp.clients.archive import AsyncArchiveClient
    from codesharp.config import DEMO
    from codesharp_learner.learner import Learner
    from codesharp_orchestrator.phases.state import LoopState
    from codesharp_orchestrator.phases.training import quarantine_broken_skills

    config = tiny_run_config(farming_attempts=16)
    config = dataclasses.replace(  # an episode per attempt: every attempt begins in a fresh world
        config, env=dataclasses.replace(config.env, open_ended=False, target_timeout=4, max_resets_per_step=8)
    )
    skills = (*certified("FindTree"), farming_skill())
    learner = Learner(config, tmp_path / "run", KEY)
    learner.set_archive(skills, goals(2))
    first = learner.train(1).farming
    summary = learner.train(1)
    farm = summary.farming["Farm"]
    assert set(summary.farming) == {"Farm"} and farm.version == 1
    assert farm.first_step_successes == farm.attempts >= 16
    assert "Farm" not in first or farm.attempts > first["Farm"].attempts  # counted over both calls
    learner.close()
    again = Learner(config, tmp_path / "run", KEY)
    assert again.restore() == 2 and again.train(0).farming == summary.farming  # the counts are checkpointed
    again.close()

    async def quarantine(url):
        events = []
        async with AsyncArchiveClient(url, TOKEN) as archive:
            state = LoopState(DEMO, None, archive, None, key=KEY, report=events.append)
            await quarantine_broken_skills(state, summary)
            return events, await archive.get_skill("Farm"), await archive.get_skill("FindTree")

    with archive_of(skills, tmp_path) as (url, _):
        events, farm_read, tree_read = asyncio.run(quarantine(url))
    assert [e["skill"] for e in events] == ["Farm"] and "first step of" in farm_read.quarantine_reason
    assert tree_read.quarantine_reason is None
