"""Zero-shot bookkeeping (rounds of versions over episodes, first attempts) and the
confidence interval."""

import numpy as np

from codesharp.evaluation.scoring import wilson_interval


def test_wilson_interval():
    low, high = wilson_interval(8, 10)
    assert 0.49 < low < 0.5 and 0.94 < high < 0.95
    assert wilson_interval(0, 0) == (0.0, 1.0)
    assert wilson_interval(0, 20)[0] == 0.0 and wilson_interval(20, 20)[1] == 1.0


def test_zero_shot_rounds_put_every_version_on_the_same_episodes():
    from codesharp_learner.evaluator import first_attempt_won, zero_shot_lanes

    rounds = zero_shot_lanes(versions=3, episodes=4, num_envs=8)
    assert [r.tolist() for r in rounds] == [[0, 1, 2, 3, 4, 5, 6, 7], [8, 9, 10, 11, -1, -1, -1, -1]]
    assert [r.tolist() for r in zero_shot_lanes(2, 8, 4)] == [
        [0, 1, 2, 3],
        [4, 5, 6, 7],
        [8, 9, 10, 11],
        [12, 13, 14, 15],
    ]
    ended = np.array([[0, 1, 0], [1, 1, 0], [0, 0, 0]], bool)
    won = np.array([[0, 0, 0], [1, 1, 0], [0, 0, 0]], bool)
    # lane 0: first attempt ends at step 1, won; lane 1: ends at step 0, lost (a later win does
    # not count); lane 2 never ends
    assert first_attempt_won(ended, won).tolist() == [True, False, False]


def test_the_solver_index_is_outside_the_archive():
    from codesharp_learner.benchmark_episodes import solver_index

    assert solver_index([0, 1, 2]) == 500 and solver_index([]) == 500
    assert solver_index([0, 499]) == 500 and solver_index([3, 500]) == 1000 and solver_index([1234]) == 1500


def test_the_health_floor_during_evaluation_is_a_setting():
    from codesharp.config import load_config
    from codesharp_learner.benchmark_episodes import min_health

    assert min_health(load_config("demo")) == 1.0
    assert min_health(load_config("demo", overrides={"evaluation": {"health_floor": False}})) == 0.0
