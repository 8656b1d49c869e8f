"""bench/probe_vision.py on a tiny synthetic store: it learns a position the frames show, and says what is wrong."""
import dataclasses

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

import schema
import visk
from bench import probe_vision
from data import sampler as sampling
from data.store import EpisodeStore
from sim.world import matrix_to_rotvec, quat_to_matrix, rotvec_to_matrix
from tests.test_train import synthetic_episode


def make_store(path, episodes, with_config=True):
    """Episodes whose wrist frames show a bright square at the place the 'fixture' is."""
    store = EpisodeStore.create(path, task="plug", sensors=("skin",), camera_hz=10)
    rng = np.random.default_rng(0)
    for i in range(episodes):
        ep = synthetic_episode(store.key_spec, rng, 12)
        x, y = ep["action"][0, :2]  # set by the square's place (see synthetic_episode)
        ep["proprio"][:, :2] = 0.0  # the hand stays put: both labels are the square's place
        info = {"config": {"fixture": {"x": float(x), "y": float(y), "yaw_deg": 0.0}}} if with_config else {}
        store.append_episode(ep, seed=i, success=True, info=info)
    return path


def test_the_encoder_learns_to_read_a_place_the_frames_show(tmp_path):
    store = EpisodeStore.open(make_store(tmp_path / "s.zarr", 24), mode="r")
    demos = sampling.load([store], [np.arange(24)], probe_vision.MODALITIES)
    target = probe_vision.labels(store, demos)["xy on the table"][0]
    test = np.flatnonzero(demos.episode >= 18)
    train = np.flatnonzero(demos.episode < 18)
    small = dataclasses.replace(visk.PRESETS["quick"], batch_size=8, lr=1e-3)
    err = probe_vision.fit(demos, target, train, test, small, steps=80, seed=0)
    guess = np.linalg.norm(target[test] - target[train].mean(0), axis=1)
    assert np.median(err) < 0.5 * np.median(guess), (np.median(err), np.median(guess))
    once, twice = (probe_vision.fit(demos, target, train, test, small, steps=3, seed=0) for _ in range(2))
    assert np.array_equal(once, twice)  # seeded: the same numbers twice


def test_the_yaw_label_is_the_fixtures_yaw_less_the_hands_turn(tmp_path):
    store = EpisodeStore.create(tmp_path / "y.zarr", task="card", sensors=("skin",), camera_hz=10)
    rng = np.random.default_rng(0)
    ep = synthetic_episode(store.key_spec, rng, 2)
    ref = quat_to_matrix(schema.PROPRIO_REFERENCE_QUAT)
    turned = ref.T @ rotvec_to_matrix([0.0, 0.0, np.radians(20.0)]) @ ref  # the hand turned 20 deg about world z
    ep["proprio"][:, 3:6] = [np.zeros(3), matrix_to_rotvec(turned)]
    store.append_episode(ep, seed=0, success=True, info={"config": {"fixture": {"x": 0.5, "y": 0.0, "yaw_deg": 5.0}}})
    demos = sampling.load([store], [np.arange(1)], probe_vision.MODALITIES)
    yaw, unit = probe_vision.labels(store, demos)["yaw from the hand"]
    assert unit == "rad"
    assert np.degrees(yaw[0, 0] - yaw[1, 0]) == pytest.approx(20.0, abs=1e-3)  # 5 deg off the heading, then -15
    assert np.degrees(yaw[0, 0]) == pytest.approx(5.0, abs=1e-3)  # the reference heading is world x


def test_a_book_store_is_labelled_with_the_red_books_place(tmp_path):
    store = EpisodeStore.create(tmp_path / "b.zarr", task="book", sensors=("skin",), camera_hz=10)
    rng = np.random.default_rng(0)
    orders = ([0, 1, 2, 3, 4, 5, 6, 7], [7, 6, 5, 4, 3, 2, 1, 0])
    for i, order in enumerate(orders):
        store.append_episode(synthetic_episode(store.key_spec, rng, 3), seed=i, success=True,
                             info={"config": {"order": order, "seed": i}})
    demos = sampling.load([store], [np.arange(2)], probe_vision.MODALITIES)
    place = probe_vision.labels(store, demos)["xy on the table"][0]
    assert place[0, 1] < -0.05 < 0.05 < place[-1, 1]  # first in the row from the left, then last
    assert place[0, 0] == place[-1, 0]  # the spines stand in one line


def test_a_store_without_fixture_positions_is_refused_by_name(tmp_path):
    store = EpisodeStore.open(make_store(tmp_path / "s.zarr", 2, with_config=False), mode="r")
    demos = sampling.load([store], [np.arange(2)], probe_vision.MODALITIES)
    with pytest.raises(ValueError, match="no fixture position"):
        probe_vision.labels(store, demos)
    result = CliRunner().invoke(cli(), ["--data", str(store.path)])
    assert result.exit_code == 2 and "no fixture position" in result.output, result.output


def cli() -> typer.Typer:
    app = typer.Typer()
    app.command()(probe_vision.main)
    return app


def test_the_cli_reports_the_error_before_the_hand_has_moved(tmp_path):
    path = make_store(tmp_path / "s.zarr", 3)  # the hand never moves: every held-out step counts
    result = CliRunner().invoke(cli(), ["--data", str(path), "--held-out", "1", "--steps", "2"])
    assert result.exit_code == 0, result.output
    assert "before the hand has moved 10 mm (12 steps)" in result.output, result.output


def test_a_held_out_count_the_store_cannot_give_is_a_usage_error(tmp_path):
    path = make_store(tmp_path / "s.zarr", 3)
    result = CliRunner().invoke(cli(), ["--data", str(path), "--held-out", "3"])
    assert result.exit_code == 2 and "between 1 and 2" in result.output, result.output
