"""The book expert on the real workcell: press, pivot, grasp and pull a held-out book out of the squeezed row."""
import numpy as np
import pytest

from sim.env import make_env
from sim.expert import run_episode
from sim.experts import make_expert
from sim.experts.book import HOVER, STEP_ASIDE, land_again_by
from sim.tasks.geom import MM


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
    # Held-out book 5 falls back upright when the fingers first let go of its top: they close on nothing,
    # rise, and press and drag it again, further.
    r = run_episode(book_env, book_env.task.held_out_configs()[5], seed=5)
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


def test_where_the_landing_is_felt_says_which_way_to_land_again():
    both, neither, plus = {-1: True, +1: True}, {-1: False, +1: False}, {-1: False, +1: True}
    assert land_again_by(1 * MM, both, STEP_ASIDE, 0) == (0.0, STEP_ASIDE)  # flat on both fingers: press
    # Felt towards a taller neighbour: on its edge, move away; after an overshoot, by half the step.
    assert land_again_by(4 * MM, both, STEP_ASIDE, 0) == (-STEP_ASIDE, STEP_ASIDE)
    assert land_again_by(-10 * MM, both, STEP_ASIDE, -1) == (STEP_ASIDE / 2, STEP_ASIDE / 2)
    assert land_again_by(10 * MM, plus, STEP_ASIDE, 0) == (-STEP_ASIDE, STEP_ASIDE)  # one finger on it
    # Felt towards a lower neighbour: that is the red top's edge, the hand overhangs by about twice the offset.
    assert np.isclose(land_again_by(5 * MM, neither, STEP_ASIDE, 0)[0], 10 * MM)
    assert np.isclose(land_again_by(-5 * MM, plus, STEP_ASIDE, 0)[0], -10 * MM)
    assert land_again_by(5 * MM, plus, STEP_ASIDE, 0)[0] == 0.0  # its edge or the taller one's: cannot tell


def test_book_expert_halves_its_step_between_two_taller_neighbours(book_env):
    # Random shelf 32: both neighbours are taller and the fingers have ~1.5 mm a side between them. Landed on
    # the +y one's edge, the hand steps 3 mm towards -y, lands on the -y one's edge, and steps back 1.5 mm.
    visited, expert = _phases_until(book_env, 32, "pivot", max_steps=150)
    assert visited == ["approach", "descend", "retreat"] * 2 + ["approach", "descend", "pivot"], visited
    assert np.isclose(expert.press_y - expert.y, -STEP_ASIDE / 2) and np.isclose(expert.step, STEP_ASIDE / 2)
