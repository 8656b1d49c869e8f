"""bench/approach_field.py: the demos' mean approach, blind to the fixture or not, on crafted demos."""
import numpy as np
from typer.testing import CliRunner

import schema
import typer
from bench import approach_field
from data.store import EpisodeStore

START = np.array([0.45, 0.0, 0.30])


def approach_store(path, episodes=24, seed=0):
    """Each demo heads from one start straight for its own fixture (sideways over 20 steps while coming
    down 3 mm a step, then down alone) and touches it at step 30; the last demo never touches."""
    store = EpisodeStore.create(path, task="plug", sensors=("skin",), camera_hz=10)
    rng = np.random.default_rng(seed)
    for i in range(episodes):
        fixture = np.array([0.45, rng.uniform(-0.08, 0.08)])
        steps = 40
        hand = np.tile(START, (steps + 1, 1))
        for t in range(1, steps + 1):
            side = min(t, 20) / 20
            hand[t, :2] = START[:2] + side * (fixture - START[:2])
            hand[t, 2] = START[2] - 0.003 * min(t, 30)
        ep = {k: np.zeros((steps, *shape), dtype) for k, (shape, dtype) in store.key_spec.items()}
        ep["proprio"][:, :3] = hand[:-1]
        ep["action"][:, :3] = np.diff(hand, axis=0)
        ep["skin"][:] = 3000.0
        if i < episodes - 1:
            ep["skin"][30:, :, 2] -= 300.0
        store.append_episode(ep, seed=i, success=True,
                             info={"config": {"fixture": {"x": fixture[0], "y": fixture[1], "yaw_deg": 0.0}}})
    return path


def table(output: str) -> dict:
    rows = {}
    for line in output.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if cells[0] in approach_field.READERS:
            rows[cells[0]] = cells[1:]
    return rows


def cli() -> typer.Typer:
    app = typer.Typer()
    app.command()(approach_field.main)
    return app


def test_a_blind_reader_goes_to_one_place_and_a_reader_of_the_fixture_to_each_touch(tmp_path):
    out = CliRunner().invoke(cli(), ["--data", str(approach_store(tmp_path / "plug.zarr")), "--neighbours", "5"])
    assert out.exit_code == 0, out.output
    assert "in 23 demos" in out.output  # the demo that never touched has no approach
    rows = table(out.output)
    blind, seen = rows["hand only"], rows["hand from the fixture"]
    assert float(seen[1]) > 0.8 and float(seen[1]) > float(blind[1]) + 0.3  # at the start only the scene tells
    assert float(seen[2]) < 3.0 < 15.0 < float(blind[2])  # followed: ends near each touch against far off
    spread_y = [float(v) for v in (blind[6].split(",")[1], seen[6].split(",")[1])]
    assert spread_y[0] < 5.0 < 30.0 < spread_y[1]  # blind: one end whatever the scene; seen: as the fixtures


def test_bad_input_is_a_usage_error(tmp_path):
    out = CliRunner().invoke(cli(), ["--data", str(tmp_path / "none.zarr")])
    assert out.exit_code == 2
    out = CliRunner().invoke(cli(), ["--data", str(approach_store(tmp_path / "p.zarr", episodes=3)),
                                     "--neighbours", "0"])
    assert out.exit_code == 2 and "must be at least 1" in out.output
    one = approach_store(tmp_path / "one.zarr", episodes=2)  # one demo touches
    out = CliRunner().invoke(cli(), ["--data", str(one)])
    assert out.exit_code == 2 and "needs at least 2" in out.output
    bare = EpisodeStore.create(tmp_path / "bare.zarr", task="plug", sensors=("skin",), camera_hz=10)
    ep = {k: np.zeros((5, *shape), dtype) for k, (shape, dtype) in bare.key_spec.items()}
    bare.append_episode(ep, seed=0, success=True)  # no configuration recorded
    out = CliRunner().invoke(cli(), ["--data", str(tmp_path / "bare.zarr")])
    assert out.exit_code == 2 and "no fixture position" in out.output
