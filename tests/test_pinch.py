"""bench/pinch.py: where a pinch's force sits, the skin's free-start change, and a real episode."""
import numpy as np
from typer.testing import CliRunner

import typer

from bench import pinch
from schema import SKIN_DIM

app = typer.Typer()
app.command()(pinch.main)


def test_centre_of_pressure_weights_points_by_their_normal_force():
    rows = np.array([[-10.0, 10.0, 3.0, 0.5, 0.0], [10.0, 10.0, 1.0, 0.0, 0.0], [10.0, -10.0, 0.0, 0.0, 0.0]])
    force, cop = pinch.centre_of_pressure(rows)
    assert force == 4.0 and np.allclose(cop, [-5.0, 10.0])
    force, cop = pinch.centre_of_pressure(np.zeros((0, 5)))
    assert force == 0.0 and np.isnan(cop).all()


def test_chip_change_is_the_largest_chip_move_from_baseline():
    skin = np.zeros((2, 10, SKIN_DIM))
    skin[1, :, 3:6] = (3.0, 4.0, 0.0)  # chip 1 moves 5 uT
    skin[1, :, 12:15] = (0.0, 0.0, 2.0)
    assert np.allclose(pinch.chip_change(skin, np.zeros(SKIN_DIM)), [0.0, 5.0])


def test_cli_rejects_a_task_that_does_not_start_pinched():
    r = CliRunner().invoke(app, ["--task", "book"])
    message = " ".join(r.output.replace("\u2502", " ").split())  # unwrap typer's error box
    assert r.exit_code == 2 and "task 'book'; allowed: plug, usb, card" in message, message


def test_one_usb_episode_reports_its_jumps_and_free_start():
    r = CliRunner().invoke(app, ["--task", "usb", "--episodes", "1"])
    assert r.exit_code == 0, r.output
    row = [line for line in r.output.splitlines() if line.startswith("| 0 |")][0].split("|")
    assert row[3].strip() == "ok" and 0.0 <= float(row[6]) < 20.0  # attempt 0 starts at its baseline
    assert "of 1 episodes jump" in r.output
