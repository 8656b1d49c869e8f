"""record.py end to end: real expert, real PyBullet, real zarr (small: a couple of quick episodes)."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import record
import schema
from data.store import EpisodeStore

ROOT = Path(__file__).resolve().parents[1]


def rec(*args):
    return CliRunner().invoke(record.app, list(map(str, args)))


def assert_same_store(a, b):
    sa, sb = EpisodeStore.open(a), EpisodeStore.open(b)
    assert len(sa) == len(sb)
    for i in range(len(sa)):
        ea, eb = sa.episode(i), sb.episode(i)
        for key in sa.keys:
            np.testing.assert_array_equal(ea[key], eb[key], err_msg=key)
        assert sa.meta(i) == sb.meta(i)


@pytest.fixture(scope="module")
def plug_store(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec") / "plug.zarr"
    result = rec("--task", "plug", "--episodes", 2, "--quick", "--out", out)
    assert result.exit_code == 0, result.output
    return out


# Book: a demo takes 200-500 steps of a solver-heavy row and a failed attempt costs as much again, so the
# test records from a root seed that keeps it to about two minutes (1; with the 3/5 expert of session 3,
# seed 0 needed four attempts).
@pytest.mark.parametrize("task, seed", [("usb", 0), ("card", 0), ("book", 1)])
def test_each_task_records_and_round_trips(tmp_path, task, seed):
    out = tmp_path / f"{task}.zarr"
    result = rec("--task", task, "--episodes", 1, "--quick", "--seed", seed, "--out", out)
    assert result.exit_code == 0, result.output
    store = EpisodeStore.open(out)
    assert len(store) == 1 and store.attrs["task"] == task
    ep = store.episode(0)
    for key, (shape, dtype) in schema.data_keys(("skin",), camera_hz=record.QUICK_CAMERA_HZ).items():
        assert ep[key].shape[1:] == shape and ep[key].dtype == dtype
    assert store.meta(0)["success"] and store.meta(0)["info"]["failure"] is None


def test_store_contents_and_summary(plug_store):
    store = EpisodeStore.open(plug_store)
    assert len(store) == 2 and store.attrs["rates"]["camera"] == record.QUICK_CAMERA_HZ
    ep = store.episode(0)
    assert np.abs(ep["action"][:, :3]).max() < 0.02  # a careful teleoperator: < 0.2 m/s at 10 Hz
    assert ep["skin"].std() > 1.0  # the skin stream is alive, not a constant
    result = rec("--summary", plug_store)
    assert result.exit_code == 0 and "episodes" in result.output and "plug" in result.output


def test_two_workers_write_the_same_store(tmp_path, plug_store):
    out = tmp_path / "k2.zarr"
    result = rec("--task", "plug", "--episodes", 2, "--quick", "--out", out, "--workers", 2)
    assert result.exit_code == 0, result.output
    assert_same_store(plug_store, out)


def test_killed_recording_resumes_to_the_same_store(tmp_path, plug_store):
    out = tmp_path / "resumed.zarr"
    cmd = [sys.executable, str(ROOT / "record.py"), "--task", "plug", "--episodes", "2", "--quick", "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while time.time() < deadline:  # kill it once the first episode is committed
        try:
            if len(EpisodeStore.open(out)) >= 1:
                break
        except ValueError:
            pass
        time.sleep(0.2)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert len(EpisodeStore.open(out)) == 1
    again = rec("--task", "plug", "--episodes", 2, "--quick", "--out", out)
    assert again.exit_code == 2 and "--resume" in again.output
    result = rec("--task", "plug", "--episodes", 2, "--quick", "--out", out, "--resume")
    assert result.exit_code == 0, result.output
    assert_same_store(plug_store, out)


@pytest.mark.parametrize("args, message", [
    (["--task", "peg"], "unknown task 'peg'"),
    (["--task", "plug", "--variation", "purple"], "unknown variation 'purple' for plug"),
    (["--task", "plug", "--sensors", "nose"], "unknown sensor 'nose'"),
    (["--task", "plug", "--workers", "0"], "must be at least 1"),
    (["--summary", "/nonexistent.zarr"], "is not a zarr store"),
])
def test_bad_arguments_exit_2_with_one_line(args, message):
    result = rec(*args)
    assert result.exit_code == 2 and message in result.output


def test_existing_store_with_other_settings_is_refused(plug_store):
    result = rec("--task", "plug", "--episodes", 2, "--out", plug_store, "--resume")  # not --quick: 30 Hz cameras
    assert result.exit_code == 2 and "recorded with other settings" in result.output
