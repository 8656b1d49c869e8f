"""The book expert on the real workcell: press, pivot, grasp and pull a held-out book out of the squeezed row."""
import numpy as np
import pytest

from sim.env import make_env
from sim.expert import run_episode
from sim.experts import make_expert
from sim.experts.book import HOVER, STEP_ASIDE


@pytest.fixture(scope="module")
def book_env():
    env = make_env("book", sensors=(), camera_hz=0)
    yield env
    env.close()


def test_book_expert_pulls_a_held_out_book(book_env):
    r = run_episode(book_env, book_env.task.held_out_configs()[1], seed=1)
    assert r["success"] and r["failure"] is None, (r["failure"], r["phase"])
    visited = [ph for i, ph in enumerate(r["phases"]) if i == 0 or r["phases"][i - 1] != ph]
    assert visited == ["approach", "descend", "pivot", "open", "reach", "grasp", "lift", "pull"]


def test_book_expert_tries_again_when_the_book_falls_back(book_env):
    # Held-out book 2 falls back upright when the fingers first let go of its top: they close on nothing,
    # rise, and press and drag it again, further.
    r = run_episode(book_env, book_env.task.held_out_configs()[2], seed=2)
    assert r["success"], (r["failure"], r["phase"])
    visited = [ph for i, ph in enumerate(r["phases"]) if i == 0 or r["phases"][i - 1] != ph]
    assert visited.count("retreat") >= 1 and visited.count("pivot") == visited.count("retreat") + 1


def _phases_until(env, seed: int, stop: str, max_steps: int = 120) -> tuple[list[str], object]:
    """Run the expert on random configuration `seed` until it first enters phase `stop`; return visited phases."""
    config = env.task.sample_config(np.random.default_rng(seed))
    obs, info = env.reset(config=config, seed=seed)
    expert = make_expert(env, seed=seed)
    expert.reset(obs, info)
    visited = [expert.phase]
    for _ in range(max_steps):
        obs, *_ = env.step(expert.act(obs))
        if expert.phase != visited[-1]:
            visited.append(expert.phase)
        if expert.phase == stop:
            break
    return visited, expert


def test_book_expert_steps_aside_when_one_finger_lands_on_a_taller_neighbour(book_env):
    # Random shelf 8: both neighbours are taller and the y estimate is 3.3 mm off towards the -y one, so only
    # the -y finger lands (on that neighbour's edge); the hand rises and lands again 3 mm towards +y.
    visited, expert = _phases_until(book_env, 8, "pivot")
    assert visited == ["approach", "descend", "retreat", "approach", "descend", "pivot"], visited
    assert np.isclose(expert.press_y - expert.y, STEP_ASIDE)


def test_book_expert_hovers_clear_of_a_taller_neighbour(book_env):
    # Random shelf 40: the -y neighbour is 20 mm taller than the red book, more than the hover height; hovering
    # at the red book's height the hand sat on that neighbour's top for the whole episode.
    visited, expert = _phases_until(book_env, 40, "descend")
    assert visited[-1] == "descend", visited
    assert expert.above > HOVER
