"""bench/face_field.py: the mean move a regression learns, on crafted searches and on a tiny store."""
import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from bench import face_field
from bench.replay import phases
from data.store import EpisodeStore
from tests.test_train import make_store


def slides(episodes=40, steps=60, speed=1.5, seed=0):
    """Each episode slides back and forth across its own unseen guess (2.5 mm off lined up, at 0), along
    a direction of its own: rows of offset, last move, move (mm) and episode."""
    rng = np.random.default_rng(seed)
    rows = {"offset": [], "last_move": [], "move": [], "episode": []}
    for e in range(episodes):
        guess, angle = rng.normal(0, 2.5, 2), rng.uniform(0, 2 * np.pi)
        d = np.array([np.cos(angle), np.sin(angle)])
        along = 8 - np.abs((np.arange(steps + 1) * speed) % 32 - 16)  # a triangle wave between -8 and 8 mm
        xy = guess + along[:, None] * d
        rows["offset"].append(xy[1:-1])
        rows["last_move"].append(xy[1:-1] - xy[:-2])
        rows["move"].append(xy[2:] - xy[1:-1])
        rows["episode"].append(np.full(steps - 1, e))
    return {k: np.concatenate(v) for k, v in rows.items()}


def test_searches_around_unseen_guesses_average_to_a_drift_home_by_place_but_not_by_last_move():
    s = slides()
    by_place = face_field.agreement(face_field.neighbour_means(s["offset"], s["move"], s["episode"], 20),
                                    s["move"], s["offset"])
    by_motion = face_field.agreement(face_field.neighbour_means(s["last_move"], s["move"], s["episode"], 20),
                                     s["move"], s["offset"])
    assert by_place["r2"] < 0.2 and by_place["speed"] < 0.75  # half the 1.5 mm/step slides or less
    assert by_place["inward_share"] > 0.7  # and what is left drifts toward lined up: far out, the demos turn back
    assert by_motion["r2"] > 0.7 and by_motion["speed"] > 1.2


def test_a_move_set_by_where_the_hand_is_is_found_from_the_offset():
    rng = np.random.default_rng(1)
    offset = rng.uniform(-8, 8, (600, 2))
    tangent = np.c_[-offset[:, 1], offset[:, 0]] / np.linalg.norm(offset, axis=1, keepdims=True)
    move = 1.5 * tangent  # circling lined up: no part toward it
    predicted = face_field.neighbour_means(offset, move, np.arange(600) % 30, 5)
    a = face_field.agreement(predicted, move, offset)
    assert a["r2"] > 0.9 and abs(a["inward"]) < 0.05 and a["around"] > 1.4
    home = face_field.agreement(-0.3 * offset / np.linalg.norm(offset, axis=1, keepdims=True), move, offset)
    assert home["inward"] == pytest.approx(0.3) and home["inward_share"] == 1.0  # straight home
    assert home["around"] == pytest.approx(0.0, abs=1e-12)
    assert face_field.agreement(-move, move, offset)["around"] == pytest.approx(-1.5)  # clockwise


def test_neighbours_come_from_other_episodes_only():
    features = np.array([[0.0], [0.1], [5.0]])
    moves = np.array([[1.0, 0], [2.0, 0], [3.0, 0]])
    out = face_field.neighbour_means(features, moves, np.array([0, 0, 1]), 1)
    np.testing.assert_array_equal(out[:, 0], [3.0, 3.0, 2.0])  # not the row's own episode, however near


def cli() -> typer.Typer:
    app = typer.Typer()
    app.command()(face_field.main)
    return app


def test_a_tiny_store_gives_its_face_steps_and_a_table(tmp_path):
    path = make_store(tmp_path / "plug.zarr", episodes=4, length=20)
    store = EpisodeStore.open(path)
    steps = face_field.face_steps(store)
    ep = store.episode(1)
    face = np.flatnonzero(phases(ep["skin"], ep["proprio"][:, 2]) == 1)
    face = face[face > 0]
    xy = ep["proprio"][:, :2].astype(np.float64) * 1000
    mine = steps["episode"] == 1
    np.testing.assert_allclose(steps["offset"][mine], xy[face] - xy[-1])
    np.testing.assert_allclose(steps["last_move"][mine], xy[face] - xy[face - 1])
    np.testing.assert_allclose(steps["move"][mine], ep["action"][face, :2] * 1000, rtol=1e-6)
    out = CliRunner().invoke(cli(), ["--data", str(path), "--neighbours", "3"])
    assert out.exit_code == 0, out.output
    assert "| offset |" in out.output and "| last move |" in out.output
    assert all(line.count("|") == 8 for line in out.output.splitlines() if line.startswith("| offset"))  # 7 cells


def test_bad_input_exits_2(tmp_path):
    path = make_store(tmp_path / "plug.zarr", episodes=2, length=12)
    assert CliRunner().invoke(cli(), ["--data", str(path), "--neighbours", "0"]).exit_code == 2
    missing = CliRunner().invoke(cli(), ["--data", str(tmp_path / "nothing.zarr")])
    assert missing.exit_code == 2


def test_rows_tied_with_the_kth_nearest_all_count():
    d = np.array([0.0, 0.0, 0.0, 0.0, 1.0])  # four rows at one place (every demo's first step)
    np.testing.assert_array_equal(face_field.nearest(d, 2), [0, 1, 2, 3])
    np.testing.assert_array_equal(face_field.nearest(np.array([3.0, 1.0, 2.0]), 2), [1, 2])
    np.testing.assert_array_equal(face_field.nearest(np.array([3.0, 1.0]), 5), [0, 1])  # k beyond the rows
