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
