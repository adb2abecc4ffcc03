"""A tiny archive and network for the learner tests."""

import functools

from codesharp.config import NetworkConfig

TINY = NetworkConfig(num_layers=1, num_heads=2, d_model=32, qkv_dim=32, mlp_dim=32, memory=8)


@functools.cache
def wood_program():
    """FindTree and MineWood (MineWood's one condition hands over to FindTree)."""
    from codesharp.sharp.compiler import compile_trusted
    from codesharp.sharp.library import library_by_name, library_sources

    specs = [library_by_name()[n] for n in ("FindTree", "MineWood")]
    return compile_trusted([(i, s.name, c) for i, s, c in library_sources(specs)])


KEY = "learner-tests-sandbox-key-0123456789"


@functools.cache
def certified(*names: str):
    """Library skills (indexed in prerequisite order) as certified archive versions."""
    from codesharp.sharp.certified import certified_library
    from codesharp.sharp.library import library_by_name

    return certified_library([library_by_name()[n] for n in names], KEY)


@functools.cache
def certified_seed(name: str, index: int):
    """A library skill without prerequisites, at ``index``, certified."""
    from codesharp.sharp.certified import certify_trusted
    from codesharp.sharp.library import library_by_name

    return certify_trusted(index, name, library_by_name()[name].to_code(index, {}), KEY)


def tiny_run_config(**learner):
    """A RunConfig small enough for tests: TINY network, 8 environments, short rollouts."""
    from codesharp.config import LearnerConfig, PPOConfig, RunConfig, SharpEnvConfig

    return RunConfig(
        preset="demo",
        network=TINY,
        ppo=PPOConfig(
            rollout=8,
            epochs=1,
            minibatches=2,
            learning_rate=3e-4,
            final_learning_rate=3e-5,
            total_updates=100,
            entropy=0.01,
        ),
        env=SharpEnvConfig(num_envs=8, reset_pool=2, episode_length=64, target_timeout=32),
        learner=LearnerConfig(
            **{
                "checkpoint_every": 2,
                "zero_shot_episodes": 8,
                "zero_shot_max_steps": 20,
                "learnability_episodes": 1,
                "learnability_timeout": 32,
                "learnability_measure_episodes": 8,
                **learner,
            }
        ),
    )
