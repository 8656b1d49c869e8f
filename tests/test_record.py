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
    assert sa.digest() == sb.digest()


def wait_for_episodes(store: Path, n: int, timeout: float = 300.0) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        try:
            if len(EpisodeStore.open(store)) >= n:
                return
        except ValueError:  # not created yet
            pass
        time.sleep(0.2)
    raise TimeoutError(f"{store} did not reach {n} episodes in {timeout:.0f} s")


def children(pid: int) -> list[int]:
    """Live child processes of pid (Linux /proc)."""
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # exited while we looked
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            kids.append(int(stat.parent.name))
    return kids


def alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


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
    assert f"digest               {store.digest()}" in result.output


def test_two_workers_write_the_same_store(tmp_path, plug_store):
    out = tmp_path / "k2.zarr"
    result = rec("--task", "plug", "--episodes", 2, "--quick", "--out", out, "--workers", 2)
    assert result.exit_code == 0, result.output
    assert_same_store(plug_store, out)


def test_killed_recording_resumes_to_the_same_store(tmp_path, plug_store):
    out = tmp_path / "resumed.zarr"
    cmd = [sys.executable, str(ROOT / "record.py"), "--task", "plug", "--episodes", "2", "--quick", "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wait_for_episodes(out, 1)  # kill it once the first episode is committed
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert len(EpisodeStore.open(out)) == 1
    again = rec("--task", "plug", "--episodes", 2, "--quick", "--out", out)
    assert again.exit_code == 2 and "--resume" in again.output
    result = rec("--task", "plug", "--episodes", 2, "--quick", "--out", out, "--resume")
    assert result.exit_code == 0, result.output
    assert_same_store(plug_store, out)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads child processes from /proc")
def test_sigterm_keeps_the_recorded_demos_and_stops_the_workers(tmp_path):
    out = tmp_path / "term.zarr"
    cmd = [sys.executable, str(ROOT / "record.py"), "--task", "plug", "--episodes", "8", "--quick", "--out", str(out),
           "--workers", "2"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wait_for_episodes(out, 1)
    workers = children(proc.pid)
    assert len(workers) >= 2  # the pool's two workers (and perhaps its resource tracker)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "interrupted" in err, err
    assert 1 <= len(EpisodeStore.open(out)) < 8
    deadline = time.time() + 15
    while any(alive(w) for w in workers) and time.time() < deadline:
        time.sleep(0.1)
    assert not [w for w in workers if alive(w)]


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
