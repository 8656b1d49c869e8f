"""The card expert on the real workcell: it swipes two held-out readers, and it gets there by touch."""
import numpy as np
import pytest

from sim.env import make_env
from sim.experts import make_expert


def run_episode(env, config, seed, touch=True):
    """(success, failure, phases visited) of one expert episode."""
    obs, info = env.reset(config, seed=seed)
    expert = make_expert(env, seed=seed, touch=touch)
    expert.reset(obs, info)
    phases = []
    for _ in range(env.task.max_steps):
        action = expert.act(obs)
        if not phases or phases[-1] != expert.phase:
            phases.append(expert.phase)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    return info["success"], info["failure"], phases


@pytest.fixture(scope="module")
def card_env():
    env = make_env("card", sensors=(), camera_hz=0)
    yield env
    env.close()


@pytest.mark.parametrize("index, felt_for_slot", [(0, False), (8, True)])
def test_card_expert_swipes_held_out_readers(card_env, index, felt_for_slot):
    success, failure, phases = run_episode(card_env, card_env.task.held_out_configs()[index], seed=index)
    assert success and failure is None, (failure, phases)
    # 0: this seed's estimate drops the card straight into the slot; 8: it lands on a wall top, and the
    # sideways sweep under a light press finds the slot
    expected = ["approach", "descend", "search", "insert", "swipe"] if felt_for_slot else \
        ["approach", "descend", "insert", "swipe"]
    assert phases[:len(expected)] == expected


def test_card_perception_error_is_seeded_and_bounded(card_env):
    obs, info = card_env.reset(card_env.task.held_out_configs()[0], seed=0)
    truth = np.array([info["config"]["fixture"]["x"], info["config"]["fixture"]["y"], 0.0])
    estimates = []
    for _ in range(2):
        expert = make_expert(card_env, seed=3)
        expert.reset(obs, info)
        estimates.append((expert.centre.copy(), expert.yaw))
    assert np.allclose(estimates[0][0], estimates[1][0]) and estimates[0][1] == estimates[1][1]
    error = np.abs(estimates[0][0] - truth)
    assert 0 < error.max() < 0.0125  # a few mm: 5 sigma of the default 2.5 mm
    other = make_expert(card_env, seed=4)
    other.reset(obs, info)
    assert not np.allclose(other.centre, estimates[0][0])
