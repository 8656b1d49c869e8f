"""bench/replay.py: phases from the skin and the hand's height, the agreement measures, and a tiny run end to end."""
import numpy as np
import pytest
import typer
from typer.testing import CliRunner

import schema
import visk
from bench import replay
from data.store import EpisodeStore
from tests.test_train import make_store, run_train, train_args


def skin_windows(change_ut):
    """(T, 10, 15) readings whose largest change from the first reading is change_ut per step."""
    skin = np.full((len(change_ut), 10, schema.SKIN_DIM), 3000.0, np.float32)
    skin[:, :, 2] += np.asarray(change_ut, np.float32)[:, None]
    return skin


def test_phases_run_from_the_first_touch_to_the_last_step_at_the_face():
    change = [5, 10, 8, 60, 20, 150, 90, 30, 40, 10]  # touches at step 3; a quiet step at the face stays face
    z = np.array([0.10, 0.08, 0.07, 0.060, 0.0605, 0.0592, 0.0600, 0.055, 0.050, 0.045])  # step 5 dips 0.8 mm
    np.testing.assert_array_equal(replay.phases(skin_windows(change), z), [0, 0, 0, 1, 1, 1, 1, 2, 2, 2])
    np.testing.assert_array_equal(replay.phases(skin_windows([5] * 4), z[:4]), [0, 0, 0, 0])  # never touched


def test_agreement_is_perfect_for_the_experts_own_moves_and_says_when_a_policy_stands_still():
    rng = np.random.default_rng(0)
    expert = rng.normal(0, 0.002, (50, 2))
    same = replay.agreement(expert, expert)
    assert same["steps"] == 50 and same["expert_mm"] == same["policy_mm"] > 1
    assert same["cosine"] == pytest.approx(1) and same["r2"] == pytest.approx(1)
    still = replay.agreement(expert, np.zeros_like(expert))
    assert still["policy_mm"] == 0 and still["r2"] == pytest.approx(1 - (expert ** 2).sum()
                                                                    / ((expert - expert.mean(0)) ** 2).sum())
    backwards = replay.agreement(expert, -0.5 * expert)
    assert backwards["cosine"] == pytest.approx(-1) and backwards["r2"] < 0


def test_follow_on_is_the_share_of_the_last_move_carried_on():
    rng = np.random.default_rng(1)
    previous = rng.normal(0, 0.002, (200, 2))
    assert replay.follow_on(previous, previous) == pytest.approx(1)
    assert replay.follow_on(previous, -0.5 * previous) == pytest.approx(-0.5)
    turned = previous @ np.array([[0.0, 1.0], [-1.0, 0.0]])  # at right angles: nothing of it carried on
    assert replay.follow_on(previous, 0.7 * previous + turned) == pytest.approx(0.7)
    assert np.isnan(replay.follow_on(np.zeros((3, 2)), previous[:3]))


def cli() -> typer.Typer:
    app = typer.Typer()
    app.command()(replay.main)
    return app


def test_a_tiny_run_replays_its_validation_episodes_as_a_rollout_would(tmp_path):
    store = make_store(tmp_path / "plug.zarr", episodes=6)
    assert run_train(*train_args(store, tmp_path / "tiny", 2)).exit_code == 0
    runner = visk.Runner(tmp_path / "tiny" / "checkpoints" / "last.pt")
    episode = EpisodeStore.open(store).episode(0)
    executed, newest = replay.replay(runner, episode)
    runner.reset(episode["skin"][0])
    by_hand = [runner.act({"wrist": episode["wrist"][t, -1], "skin": episode["skin"][t, -1],
                           "proprio": episode["proprio"][t]}) for t in range(len(episode["action"]))]
    np.testing.assert_allclose(executed, by_hand, rtol=1e-5, atol=1e-7)  # the deploy path, ensemble included
    assert newest.shape == executed.shape == episode["action"].shape
    out = CliRunner().invoke(cli(), ["--ckpt", str(tmp_path / "tiny"), "--split", "train"])
    assert out.exit_code == 0, out.output
    rows = [line[line.index("| tiny |"):].split(" | ") for line in out.output.splitlines() if "| tiny |" in line]
    assert {"approach", "face", "start"} <= {r[1] for r in rows}  # the synthetic skin is pressed from step 5 on
    assert all(len(r) == 12 for r in rows)  # run, phase, steps, 5 lateral measures, 2 follow-ons, 2 vertical
    steps = {r[1]: int(r[2]) for r in rows}
    assert 0 < steps["start"] <= steps["approach"]  # the start is the approach's first steps
    assert sum(steps.values()) - steps["start"] == sum(len(EpisodeStore.open(store).episode(int(i))["action"])
                                                       for i in EpisodeStore.open(store).split(0.1, 0)[0])


def test_bad_input_is_a_usage_error(tmp_path):
    bad = CliRunner().invoke(cli(), ["--ckpt", str(tmp_path / "nothing")])
    assert bad.exit_code == 2 and "no checkpoint at" in bad.output
    card = make_store(tmp_path / "card.zarr", episodes=3, length=12, task="card")
    assert run_train(*train_args(card, tmp_path / "card", 1)).exit_code == 0
    out = CliRunner().invoke(cli(), ["--ckpt", str(tmp_path / "card")])
    assert out.exit_code == 2 and "no approach to a touch to replay" in out.output
    out = CliRunner().invoke(cli(), ["--ckpt", str(tmp_path / "card"), "--split", "test"])
    assert out.exit_code == 2 and "unknown split 'test'" in out.output


def test_a_book_run_replays_its_approach_and_its_drag(tmp_path):
    book = make_store(tmp_path / "book.zarr", episodes=3, length=12, task="book")
    assert run_train(*train_args(book, tmp_path / "book", 1)).exit_code == 0
    out = CliRunner().invoke(cli(), ["--ckpt", str(tmp_path / "book"), "--split", "train"])
    assert out.exit_code == 0, out.output
    phases = {line[line.index("| book |"):].split(" | ")[1] for line in out.output.splitlines() if "| book |" in line}
    assert phases == {"approach", "start", "drag"}  # the synthetic gripper never opens: no grasp
