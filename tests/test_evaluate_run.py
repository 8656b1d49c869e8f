"""evaluate.py run end to end: a tiny real checkpoint in the real simulator (short capped rollouts)."""
import csv
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

import evaluate
from tests.test_train import make_store, run_train, train_args

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval")
    store = make_store(root / "plug.zarr", episodes=4, length=12)
    result = run_train(*train_args(store, root / "run", 2))
    assert result.exit_code == 0, result.output
    return root / "run"


def evaluate_run(*args):
    return CliRunner().invoke(evaluate.app, ["run", *map(str, args)])


def test_tiny_checkpoint_evaluates_and_worker_count_does_not_matter(tiny_run):
    common = ["--ckpt", tiny_run, "--episodes", 2, "--max-steps", 4, "--trace", 1]
    one = evaluate_run(*common, "--name", "w1")
    two = evaluate_run(*common, "--name", "w2", "--workers", 2)
    assert one.exit_code == 0 and two.exit_code == 0, one.output + two.output
    r1 = json.loads((tiny_run / "eval" / "w1.json").read_text())
    r2 = json.loads((tiny_run / "eval" / "w2.json").read_text())
    assert r1["task"] == "plug" and r1["tactile"] == "skin" and r1["episodes"] == 2 and r1["configs"] == "held-out"
    assert [r["config_id"] for r in r1["results"]] == [0, 1]
    strip = lambda rs: [{k: v for k, v in r.items() if k != "wall_s"} for r in rs]  # noqa: E731
    assert strip(r1["results"]) == strip(r2["results"])
    assert all(r["steps"] == 4 and r["failure"] == "timeout" for r in r1["results"])
    assert all(r["closest_mm"] is None for r in r1["results"])  # 4 steps from the start pose never reach the strip
    assert all(r["deepest_mm"] is None for r in r1["results"])  # nor line up with its slots
    assert all(r["lined_up"] is False for r in r1["results"])
    assert r1["machine"]["pybullet"] == "3.2.7" and r1["machine"]["torch_cpu_kernels"]
    # --trace 1: the first rollout step by step, the same from either worker count; the second not traced
    t1, t2 = ((tiny_run / "eval" / f"{n}-cfg0-trace.csv").read_text() for n in ("w1", "w2"))
    assert t1 == t2 and not (tiny_run / "eval" / "w1-cfg1-trace.csv").exists()
    header, *rows = t1.splitlines()
    assert header == "step,tcp_x_mm,tcp_y_mm,tcp_z_mm,lag_x_mm,lag_y_mm,lag_z_mm,gripper" and len(rows) == 4


def test_a_rollout_that_blows_up_is_a_failure_not_a_crash(tiny_run, tmp_path):
    state = torch.load(tiny_run / "checkpoints" / "last.pt", weights_only=True)
    state["model"] = {k: v.float().fill_(float("nan")) if v.is_floating_point() else v for k, v in state["model"].items()}
    bad = tmp_path / "run" / "checkpoints" / "last.pt"
    bad.parent.mkdir(parents=True)
    torch.save(state, bad)
    result = evaluate_run("--ckpt", tmp_path / "run", "--episodes", 1, "--max-steps", 3)
    assert result.exit_code == 0, result.output
    (row,) = json.loads(next((tmp_path / "run" / "eval").glob("*.json")).read_text())["results"]
    assert not row["success"] and row["failure"].startswith("error:") and "non-finite" in row["failure"]


def test_unknown_variation_and_missing_sensor_are_usage_errors(tiny_run, tmp_path):
    result = evaluate_run("--ckpt", tiny_run, "--variation", "purple")
    assert result.exit_code == 2 and "unknown variation 'purple' for plug" in result.output
    state = torch.load(tiny_run / "checkpoints" / "last.pt", weights_only=True)
    state["run"]["sensors"] = []
    path = tmp_path / "nosensor.pt"
    torch.save(state, path)
    result = evaluate_run("--ckpt", path)
    assert result.exit_code == 2 and "the policy reads ['skin']" in result.output


def test_skin_ablation_feeds_the_reset_reading_and_is_named_apart(tiny_run):
    result = evaluate_run("--ckpt", tiny_run, "--episodes", 1, "--max-steps", 3, "--ablate-skin")
    assert result.exit_code == 0, result.output
    summary = json.loads((tiny_run / "eval" / "in-domain-held-out-skin0-ablate-skin.json").read_text())
    assert summary["ablate_skin"] is True and summary["results"][0]["steps"] == 3


def test_other_smoothing_is_recorded_and_named_apart(tiny_run):
    result = evaluate_run("--ckpt", tiny_run, "--episodes", 1, "--max-steps", 2, "--ensemble-k", -10)
    assert result.exit_code == 0, result.output
    summary = json.loads((tiny_run / "eval" / "in-domain-held-out-skin0-k-10.json").read_text())
    assert summary["ensemble_k"] == -10.0 and evaluate.diagnostic(summary)


def test_sigterm_to_reproduce_stops_its_running_stage_cleanly(tmp_path):
    """A scheduler's SIGTERM reaches reproduce only; reproduce passes it on, so the stage stops its workers."""
    ready, stopped = tmp_path / "ready", tmp_path / "stopped"
    stage_code = ("import signal, sys, time\n"
                  "signal.signal(signal.SIGTERM, signal.default_int_handler)\n"
                  f"open({str(ready)!r}, 'w').close()\n"
                  "try:\n    time.sleep(120)\n"
                  f"except KeyboardInterrupt:\n    open({str(stopped)!r}, 'w').write('clean')\n    sys.exit(130)\n")
    reproduce_code = ("import signal, typer, evaluate\n"
                      "signal.signal(signal.SIGTERM, signal.default_int_handler)  # as evaluate.py's __main__ does\n"
                      f"try:\n    evaluate.stage(['-c', {stage_code!r}], 'a stage')\n"
                      "except typer.Exit as e:  # what typer makes of it in the CLI\n    raise SystemExit(e.exit_code)\n")
    proc = subprocess.Popen([sys.executable, "-c", reproduce_code], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while not ready.exists() and time.time() < deadline:
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "interrupted (a stage)" in err, err
    assert stopped.read_text() == "clean"


def test_face_search_says_where_and_how_far_the_pins_slid():
    from evaluate import face_search

    mm = 1e-3
    got = face_search([np.array([-3, 4]) * mm, np.array([-3, 4]) * mm, np.array([0, 0]) * mm],
                      [np.array([0.0, 0.0]), np.array([0.3, 0.4]) * mm, np.array([-2, 0]) * mm])
    assert got == {"face_offset_mm": 5.0, "face_offset_xy_mm": [-3.0, 4.0], "face_path_mm": 5.0,
                   "face_steps": 3, "face_command_mm": 0.5}
    assert face_search([], []) == {}


def test_touch_response_is_the_move_towards_the_holes_after_the_first_touch():
    from evaluate import touch_response
    from sim.tasks import TASKS

    mm = 1e-3
    off = np.array([-3, 4]) * mm  # the holes lie towards (+3, -4)
    towards, away, across = np.array([0.6, -0.8]) * mm, np.array([-0.3, 0.4]) * mm, np.array([0.8, 0.6]) * mm
    assert touch_response(off, [towards, towards, across]) == {"touch_offset_mm": 5.0, "touch_toward_mm": 1.0}
    assert touch_response(off, [away, away, across])["touch_toward_mm"] == -0.5
    assert touch_response(None, []) == {} and touch_response(off, []) == {}
    # world xy commands are projected on fixture-plane offsets: right only while those fixtures are never yawed
    assert TASKS["plug"].yaw_deg == TASKS["usb"].yaw_deg == (0.0, 0.0)


def test_a_book_rollout_reports_how_far_the_books_came_and_how_hard_the_red_one_was_pressed(tmp_path):
    book = make_store(tmp_path / "book.zarr", episodes=3, length=12, task="book")
    assert run_train(*train_args(book, tmp_path / "run", 1)).exit_code == 0
    result = evaluate_run("--ckpt", tmp_path / "run", "--episodes", 1, "--max-steps", 3, "--trace", 1)
    assert result.exit_code == 0, result.output
    (row,) = json.loads(next((tmp_path / "run" / "eval").glob("*.json")).read_text())["results"]
    with next((tmp_path / "run" / "eval").glob("*-cfg0-trace.csv")).open() as f:
        trace = list(csv.DictReader(f))
    assert len(trace) == row["steps"] == 3  # the books' progress step by step, its largest as in the row
    assert abs(max(float(t["tilt_deg"]) for t in trace) - row["tilt_deg"]) <= 0.056  # rounded to 0.01 and 0.1
    assert row["tilt_deg"] < 1.0 and row["other_tilt_deg"] < 1.0 and row["out_mm"] < 0  # three steps off the shelf
    assert row["press_n"] == 0.0  # the demos' gripper stays closed, so it is measured, and nothing touched the book
