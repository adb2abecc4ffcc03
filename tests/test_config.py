"""The typed configuration: presets, TOML overrides and the errors that say how to fix them."""

import pytest

from codesharp.config import PRESETS, ConfigError, RunConfig, load_config


def test_paper_preset_is_tables_6_to_8():
    paper = PRESETS["paper"]
    assert (
        paper.network.num_layers,
        paper.network.num_heads,
        paper.network.d_model,
        paper.network.qkv_dim,
        paper.network.mlp_dim,
        paper.network.memory,
        paper.network.gate_bias,
    ) == (2, 8, 256, 256, 256, 128, 2.0)
    assert paper.ppo.rollout == 128  # gradient window
    assert (
        paper.ppo.learning_rate,
        paper.ppo.final_learning_rate,
        paper.ppo.gamma,
        paper.ppo.entropy,
        paper.ppo.clip,
        paper.ppo.gae_lambda,
    ) == (2e-5, 2e-6, 0.99, 0.02, 0.2, 0.99)
    assert paper.env.num_envs == 512
    assert paper.schedule_updates() == 100 * 10 * 4096 // 128  # the iterations' budget
    assert paper.env_step_budget == 100 * 10 * 4096 * 512 and round(paper.env_step_budget / 1e9, 1) == 2.1  # Table 7
    assert paper.schedule_updates() * paper.ppo.rollout * paper.env.num_envs == paper.env_step_budget
    assert (paper.env.episode_length, paper.env.target_timeout) == (4096, 300)
    loop = paper.loop
    assert (
        loop.iterations,
        loop.training_episodes,
        loop.mutation_start,
        loop.proposals,
        loop.mutations,
        loop.judge_keep,
        loop.repairs,
    ) == (100, 10, 15, 10, 5, 2, 3)
    assert paper.learner.learnability_episodes == 5  # Table 6: proposal evaluation episodes
    for preset in PRESETS.values():  # §2.5: a target times out after 300 steps
        assert preset.learner.learnability_timeout == 300 and preset.learner.learnability_measure_episodes >= 64
        # Table 6 read as one budget: an iteration's candidates train as long as its epoch.
        learner, loop = preset.learner, preset.loop
        assert learner.learnability_episodes * loop.judge_keep == loop.training_episodes


def test_the_equal_budget_run_reads_table_6_as_the_presets_do():
    from pathlib import Path

    config = load_config("demo", Path(__file__).parent.parent / "docs" / "benchmarks" / "equal-budget.toml")
    assert config.learner.learnability_episodes * config.loop.judge_keep == config.loop.training_episodes
    assert config.env_step_budget == 3_276_800


def test_demo_preset_is_small():
    demo = load_config("demo")
    assert demo.preset == "demo" and demo.env.num_envs <= 64 and demo.network.d_model <= 64


def test_toml_overrides(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text("[ppo]\nlearning_rate = 1e-3\nfinal_learning_rate = 1\n[env]\nreward_scaling = false\n")
    with pytest.raises(ConfigError, match="final one at most"):
        load_config("demo", path)
    path.write_text("[ppo]\nlearning_rate = 1e-3\n[env]\nreward_scaling = false\n[loop]\niterations = 2\n")
    config = load_config("demo", path, {"learner": {"tau_learn": 0.2}})
    assert config.ppo.learning_rate == 1e-3 and not config.env.reward_scaling
    assert config.loop.iterations == 2 and config.learner.tau_learn == 0.2
    assert config.network == PRESETS["demo"].network


@pytest.mark.parametrize(
    "text, message",
    [
        ("[ppo]\nlr = 1\n", "unknown key ppo.lr; valid keys"),
        ("[nope]\nx = 1\n", "unknown key nope"),
        ("ppo = 3\n", "must be a table"),
        ("[env]\nnum_envs = 'many'\n", "env.num_envs must be a int"),
        ("[env]\nreward_scaling = 1\n", "env.reward_scaling must be a bool"),
        ("[env]\nnum_envs = 30\n", "divisible by ppo.minibatches"),
        ("[learner]\ntau_learn = 1.5\n", "tau_learn must be in"),
        ("[learner]\nlearnability_episodes = 0\n", "learnability_episodes must be above 0"),
        ("[ppo\n", "cannot read config file"),
    ],
)
def test_bad_config_files_say_what_to_fix(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_config("demo", path)


def test_unknown_preset_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="choose one of"):
        load_config("huge")
    with pytest.raises(ConfigError, match="cannot read"):
        load_config("demo", tmp_path / "absent.toml")
    assert isinstance(load_config("paper"), RunConfig)


def test_evaluation_settings_and_their_errors(tmp_path):
    from codesharp.config import BENCHMARK_NAMES
    from codesharp.evaluation.benchmarks import BENCHMARKS

    assert BENCHMARK_NAMES == tuple(BENCHMARKS)
    paper, demo = PRESETS["paper"].evaluation, load_config("demo").evaluation
    assert (paper.max_steps, paper.eval_every, paper.health_floor, paper.solver_index) == (10_000, 10, True, 500)
    assert demo.eval_every == 0 and demo.episodes < paper.episodes
    path = tmp_path / "eval.toml"
    path.write_text('[evaluation]\nbenchmarks = ["mines", "crafting"]\nepisodes = 8\n')
    assert load_config("demo", path).evaluation.benchmarks == ("mines", "crafting")
    path.write_text('[evaluation]\nbenchmarks = ["cooking"]\n')
    with pytest.raises(ConfigError, match="choose one or more of"):
        load_config("demo", path)
    with pytest.raises(ConfigError, match="eval_every >= 0"):
        load_config("demo", overrides={"evaluation": {"eval_every": -1}})


def test_every_setting_is_read():
    """A setting that no code reads must not exist: each field of the config's sections is
    read as an attribute somewhere in the sources, or by a method of its own section other
    than its validation."""
    import ast
    import dataclasses
    import re
    from pathlib import Path

    import codesharp.config as config_module

    root = Path(__file__).resolve().parents[1]
    own = Path(config_module.__file__)
    sources = "\n".join(
        p.read_text() for d in ("shared", "services") for p in (root / d).rglob("*.py") if p.resolve() != own.resolve()
    )
    read_by_methods = {
        node.attr
        for fn in ast.walk(ast.parse(own.read_text()))
        if isinstance(fn, ast.FunctionDef) and fn.name != "__post_init__"
        for node in ast.walk(fn)
        if isinstance(node, ast.Attribute)
    }
    config = load_config("paper")
    unread = [
        f"{section.name}.{field.name}"
        for section in dataclasses.fields(config)
        if dataclasses.is_dataclass(value := getattr(config, section.name))
        for field in dataclasses.fields(value)
        if field.name not in read_by_methods and not re.search(rf"\.{field.name}\b", sources)
    ]
    assert unread == []


def test_the_learning_rate_decays_over_the_runs_budget_or_a_fixed_count():
    import numpy as np
    import optax

    from codesharp_learner.ppo import learning_rate

    demo = load_config("demo")
    assert demo.schedule_updates() == 6 * 512 // 32
    assert load_config("demo", overrides={"loop": {"iterations": 12}}).schedule_updates() == 12 * 16  # --resume longer
    assert load_config("demo", overrides={"ppo": {"total_updates": 50}}).schedule_updates() == 50
    ppo = demo.ppo
    rates = [float(learning_rate(ppo, 96, u)) for u in (0, 48, 96, 200)]
    assert rates == pytest.approx(
        [
            ppo.learning_rate,
            (ppo.learning_rate + ppo.final_learning_rate) / 2,
            ppo.final_learning_rate,
            ppo.final_learning_rate,
        ]
    )
    steps = ppo.epochs * ppo.minibatches  # optimiser steps per update: the same line as optax's
    reference = optax.linear_schedule(ppo.learning_rate, ppo.final_learning_rate, 96 * steps)
    counts = np.arange(0, 120 * steps, 7)
    np.testing.assert_allclose(
        [float(learning_rate(ppo, 96, c / steps)) for c in counts], [float(reference(c)) for c in counts], rtol=1e-5
    )
    with pytest.raises(ConfigError, match="total_updates"):
        load_config("demo", overrides={"ppo": {"total_updates": -1}})
