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
    # 0: this seed's estimate drops the card straight into the slot; 8: it lands on a slope or a wall top, and
    # the sideways sweep under a light press finds the slot
    assert phases[:2] == ["approach", "descend"] and phases[-2:] == ["insert", "swipe"]
    assert ("search" in phases) == felt_for_slot


@pytest.mark.parametrize("touch", [True, False])
def test_card_touch_turns_a_misjudged_yaw_into_line(card_env, touch):
    """Lowered 6 deg off the slot's line, the card wedges between the slopes: felt, the walls' moment turns the
    hand into line and the swipe succeeds; not felt, the swipe runs along the wrong line and fails."""
    config = card_env.task.sample_config(np.random.default_rng(100))
    obs, info = card_env.reset(config, seed=100)
    expert = make_expert(card_env, seed=100, touch=touch, perception_yaw_deg=0.0)
    expert.reset(obs, info)
    expert._set_yaw(expert.yaw - np.radians(6.0))
    for _ in range(card_env.task.max_steps):
        obs, _, terminated, truncated, info = card_env.step(expert.act(obs))
        if terminated or truncated:
            break
    assert info["success"] == touch, info
    off = abs(np.degrees(expert.yaw) - config["fixture"]["yaw_deg"])
    assert (off < 1.5) if touch else (off == pytest.approx(6.0)), off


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
