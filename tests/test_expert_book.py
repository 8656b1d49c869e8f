"""The book expert on the real workcell: press, pivot, grasp and pull a held-out book out of the squeezed row."""
import pytest

from sim.env import make_env
from sim.expert import run_episode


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
