"""Sampler and training script on tiny synthetic stores: pairing, statistics, learning, resume, DDP, errors."""
import csv
import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

import schema
import train
import visk
from data import sampler as sampling
from data.store import EpisodeStore

ROOT = Path(__file__).resolve().parents[1]


def synthetic_episode(spec: dict, rng, length: int) -> dict:
    """A task a policy can learn: the wrist camera shows a bright square whose position sets the
    x/y action for the whole episode; the skin is pressed from step 5 on, by an amount that sets
    the z action. Everything else is noise."""
    px, py = rng.integers(10, 100, 2)
    press = rng.uniform(50, 400)
    rest = rng.normal(3000, 500, schema.SKIN_DIM)
    ep = {}
    for key, (shape, dtype) in spec.items():
        if dtype == "uint8":
            ep[key] = rng.integers(0, 40, (length, *shape), dtype=np.uint8)
    ep["wrist"][..., py:py + 18, px:px + 18, :] = 255
    contact = (np.arange(length) >= 5).astype(np.float32)
    skin = rest + rng.normal(0, 2, (length, *spec["skin"][0]))
    skin.reshape(length, -1, len(schema.SKIN_CHIPS), 3)[..., 2] -= press * contact[:, None, None]  # every chip's z
    ep["skin"] = skin.astype(np.float32)
    ep["proprio"] = rng.normal(0, 0.1, (length, schema.PROPRIO_DIM)).astype(np.float32)
    action = np.zeros((length, schema.ACTION_DIM), np.float32)
    action[:, 0], action[:, 1] = (px - 55) / 45 * 0.01, (py - 55) / 45 * 0.01
    action[:, 2] = -press / 400 * 0.01 * contact
    action[:, 6] = 1.0  # gripper closed throughout: a constant dimension
    ep["action"] = action
    return ep


def make_store(path, episodes=12, length=20, sensors=("skin",), camera_hz=10, seed=0, task="plug"):
    store = EpisodeStore.create(path, task=task, sensors=sensors, camera_hz=camera_hz)
    rng = np.random.default_rng(seed)
    for i in range(episodes):
        store.append_episode(synthetic_episode(store.key_spec, rng, length + i % 3), seed=i, success=True)
    return Path(path)


@pytest.fixture(scope="module")
def store_path(tmp_path_factory):
    # 24 square positions: without random shift (the quick preset) 12 were too few to interpolate the
    # held-out episodes' x/y from (val 0.61 of the constant guess; with 24, 0.22)
    return make_store(tmp_path_factory.mktemp("demos") / "plug.zarr", episodes=24)


def run_train(*args):
    result = CliRunner().invoke(train.app, [str(a) for a in args])
    return result


def train_args(store, out, steps, *extra):
    return ["--data", store, "--modalities", "wrist,skin", "--steps", steps, "--batch-size", 8,
            "--out", out, "--device", "cpu", "--eval-every", 10, "--checkpoint-every", 10, *extra]


# --- sampler -----------------------------------------------------------------------------------
def test_sample_pairs_a_step_with_the_chunk_starting_at_that_step(tmp_path):
    path = make_store(tmp_path / "s.zarr", episodes=3, length=14, sensors=("skin", "digit"), camera_hz=30)
    store = EpisodeStore.open(path)
    demos = sampling.load([store], [np.arange(3)], "cam,wrist,skin,digit,proprio", digit_mode="first")
    start, end = store.episode_bounds(1)
    ep = store.episode(1)
    t = start + 4
    batch = sampling.Sampler(demos, seed=0).batch(np.array([t, end - 3]))
    np.testing.assert_array_equal(batch["action"][0].numpy(), ep["action"][4:14])  # the SAME step, not t + 1
    np.testing.assert_array_equal(batch["mask"][0].numpy(), 1)
    np.testing.assert_array_equal(batch["mask"][1].numpy(), [1, 1, 1] + [0] * 7)  # chunk runs past the end
    np.testing.assert_array_equal(batch["action"][1, :3].numpy(), ep["action"][-3:])
    np.testing.assert_array_equal(batch["cam2"][0].numpy(), ep["cam2"][4, -1])  # latest frame of the window
    baseline = np.median(ep["skin"].reshape(-1, 15)[:5], axis=0)
    np.testing.assert_allclose(batch["skin"][0].numpy(), ep["skin"][4, -1] - baseline, atol=1e-3)
    np.testing.assert_array_equal(batch["digit_left"][0].numpy(),
                                  ep["digit_left"][4, -1].astype(np.int16) - ep["digit_left"][0, 0])
    np.testing.assert_array_equal(batch["proprio"][0].numpy(), ep["proprio"][4])


def test_history_sampler_sees_the_last_steps_and_the_first_step_before_the_start(tmp_path):
    path = make_store(tmp_path / "s.zarr", episodes=3, length=14)
    store = EpisodeStore.open(path)
    demos = sampling.load([store], [np.arange(3)], "wrist,skin,proprio")
    start, _ = store.episode_bounds(1)
    ep = store.episode(1)
    batch = sampling.Sampler(demos, seed=0, history=3).batch(np.array([start + 1, start + 6]))
    assert batch["wrist"].shape == (2, 3, 128, 128, 3) and batch["skin"].shape == (2, 3, schema.SKIN_DIM)
    np.testing.assert_array_equal(batch["wrist"][0].numpy(), ep["wrist"][[0, 0, 1], -1])  # oldest first
    np.testing.assert_array_equal(batch["proprio"][1].numpy(), ep["proprio"][4:7])
    np.testing.assert_array_equal(batch["action"][1, :8].numpy(), ep["action"][6:14])  # the chunk still starts at t


def test_statistics_cover_every_training_store(tmp_path):
    a = EpisodeStore.open(make_store(tmp_path / "a.zarr", episodes=2, seed=1))
    b = EpisodeStore.open(make_store(tmp_path / "b.zarr", episodes=2, seed=2))
    both = sampling.statistics(sampling.load([a, b], [[0, 1], [0, 1]], "wrist,skin"))
    only_a = sampling.statistics(sampling.load([a], [[0, 1]], "wrist,skin"))
    readings = np.concatenate([sampling.load([s], [[0, 1]], "wrist,skin").skin_readings for s in (a, b)])
    np.testing.assert_allclose(both["skin_scale"], visk.skin_scale(readings))
    assert not np.allclose(both["skin_scale"], only_a["skin_scale"])
    assert both["skin_scale"].min() >= 100.0
    assert both["action_half_range"][6] == sampling.ACTION_HALF_RANGE_FLOOR  # constant gripper -> centre


def test_sampler_is_seeded_and_its_state_round_trips(store_path):
    demos = sampling.load([EpisodeStore.open(store_path)], [np.arange(4)], "wrist")
    s1, s2 = sampling.Sampler(demos, seed=3), sampling.Sampler(demos, seed=3)
    state = s1.state_dict()
    first = s1.sample(4)["action"]
    torch.testing.assert_close(first, s2.sample(4)["action"])
    s2.load_state_dict(state)
    torch.testing.assert_close(first, s2.sample(4)["action"])


def test_augmentation_shifts_by_at_most_the_padding_and_is_seeded():
    images = torch.zeros(64, 128, 128, 3, dtype=torch.uint8)
    images[:, 60:68, 60:68] = 255
    torch.manual_seed(0)
    out = train.augment(images)
    assert out.shape == (64, 3, 128, 128) and out.dtype == torch.float32 and out.min() >= 0 and out.max() <= 1
    rows = out[:, 0].amax(2).argmax(1)  # first bright row of each image
    assert rows.min() >= 56 and rows.max() <= 64 and len(rows.unique()) > 3
    assert len(out[:, :, 0, 0].unique()) > 3  # contrast moved the black background
    torch.manual_seed(0)
    torch.testing.assert_close(train.augment(images), out)
    unshifted = train.augment(images, pad=0)  # the quick preset: colour jitter only
    assert (unshifted[:, 0].amax(2).argmax(1) == 60).all()


def test_augmentation_gives_the_frames_of_a_history_one_draw():
    images = torch.zeros(16, 3, 128, 128, 3, dtype=torch.uint8)
    images[:, :, 60:68, 60:68] = 255
    images[:, :, :, :, 1] = 90
    out = train.augment(images)
    assert out.shape == (16, 3, 3, 128, 128)
    torch.testing.assert_close(out[:, 1:], out[:, :1].expand(-1, 2, -1, -1, -1))  # same shift and jitter
    assert len(out[:, 0, 1, 0, 0].unique()) > 3  # but different across samples


# --- training ---------------------------------------------------------------------------------
def read_rows(run):
    with open(run / "metrics.csv") as f:
        return list(csv.DictReader(f))


def test_loss_falls_on_a_tiny_store(store_path, tmp_path):
    result = run_train(*train_args(store_path, tmp_path / "run", 240, "--eval-every", 80, "--checkpoint-every", 240))
    assert result.exit_code == 0, result.output
    rows = read_rows(tmp_path / "run")
    assert [int(r["step"]) for r in rows] == [80, 160, 240]
    assert float(rows[-1]["train_loss"]) < 0.5 * float(rows[0]["train_loss"])
    # held-out episodes: clearly better than the best constant guess, so it reads the observations
    store = EpisodeStore.open(store_path)
    train_ids, val_ids = store.split(0.1, 0)
    stats = sampling.statistics(sampling.load([store], [train_ids], "wrist,skin"))
    norm = lambda a: (a - stats["action_centre"]) / stats["action_half_range"]
    best_constant = norm(sampling.load([store], [train_ids], "wrist").actions).mean(0)
    constant_loss = ((norm(sampling.load([store], [val_ids], "wrist").actions) - best_constant) ** 2).mean()
    assert float(rows[-1]["val_loss"]) < 0.6 * constant_loss
    assert float(rows[-1]["samples_per_s"]) > 0 and 0 <= float(rows[-1]["data_share"]) < 1
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["model"]["modalities"] == ["wrist", "skin"] and config["run"]["steps"] == 240
    where = config["run"]["machine"]  # what the curve can depend on beyond code and seed
    assert where["torch"] == torch.__version__ and where["threads"] == torch.get_num_threads() and where["cpu"]
    assert sorted(p.name for p in (tmp_path / "run" / "checkpoints").iterdir()) == ["240.pt", "last.pt"]


def test_frozen_skin_keeps_each_episodes_first_reading_and_the_real_scale(store_path):
    store = EpisodeStore.open(store_path)
    demos = sampling.load([store], [np.arange(4)], "wrist,skin")
    frozen = sampling.frozen_skin(demos)
    np.testing.assert_array_equal(frozen.skin, demos.skin[demos.start])
    assert len(np.unique(frozen.skin, axis=0)) == 4  # one reading per episode
    assert not np.array_equal(frozen.skin, demos.skin)  # the synthetic press from step 5 on is gone
    np.testing.assert_array_equal(sampling.statistics(frozen)["skin_scale"], sampling.statistics(demos)["skin_scale"])
    np.testing.assert_array_equal(frozen.actions, demos.actions)


def test_freeze_skin_run_says_so_and_is_kept_out_of_tables(store_path, tmp_path):
    import evaluate

    result = run_train(*train_args(store_path, tmp_path / "run", 2, "--freeze-skin"))
    assert result.exit_code == 0, result.output
    assert json.loads((tmp_path / "run" / "config.json").read_text())["run"]["freeze_skin"] is True
    assert evaluate.checkpoint_info(tmp_path / "run")["freeze_skin"] is True
    assert evaluate.diagnostic({"freeze_skin": True}) and not evaluate.diagnostic({"freeze_skin": False})
    no_skin = run_train("--data", store_path, "--modalities", "wrist", "--freeze-skin", "--out", tmp_path / "r")
    assert no_skin.exit_code == 2 and "--freeze-skin needs a policy that reads the skin" in no_skin.output


def test_checkpoint_rebuilds_the_policy_without_the_store(store_path, tmp_path):
    assert run_train(*train_args(store_path, tmp_path / "run", 2)).exit_code == 0
    ckpt = torch.load(tmp_path / "run" / "checkpoints" / "last.pt", weights_only=True)
    assert ckpt["step"] == 2 and ckpt["config"]["keys"] == ["wrist", "skin"]
    runner = visk.Runner(tmp_path / "run" / "checkpoints" / "last.pt")
    stats = json.loads((tmp_path / "run" / "config.json").read_text())["stats"]
    np.testing.assert_allclose(runner.policy.skin_scale.numpy(), stats["skin_scale"], rtol=1e-6)
    ep = EpisodeStore.open(store_path).episode(0)
    runner.reset(ep["skin"][0])
    action = runner.act({"wrist": ep["wrist"][0, -1], "skin": ep["skin"][0, -1], "proprio": ep["proprio"][0]})
    assert action.shape == (7,) and np.isfinite(action).all()


def test_resume_gives_the_same_weights_as_an_uninterrupted_run(store_path, tmp_path):
    assert run_train(*train_args(store_path, tmp_path / "whole", 20)).exit_code == 0
    assert run_train(*train_args(store_path, tmp_path / "split", 10)).exit_code == 0
    result = run_train(*train_args(store_path, tmp_path / "split", 20, "--resume"))
    assert result.exit_code == 0, result.output
    whole = torch.load(tmp_path / "whole" / "checkpoints" / "last.pt", weights_only=True)
    split = torch.load(tmp_path / "split" / "checkpoints" / "last.pt", weights_only=True)
    assert split["step"] == 20
    for name, value in whole["model"].items():
        torch.testing.assert_close(split["model"][name], value, rtol=0, atol=0, msg=name)
    assert [r["train_loss"] for r in read_rows(tmp_path / "split")] == [r["train_loss"] for r in read_rows(tmp_path / "whole")]
    # and without --resume an existing run is not overwritten
    again = run_train(*train_args(store_path, tmp_path / "split", 20))
    assert again.exit_code == 2 and "pass --resume" in again.output


def test_a_run_from_before_a_preset_field_existed_resumes(store_path, tmp_path):
    assert run_train(*train_args(store_path, tmp_path / "old", 10)).exit_code == 0
    last = tmp_path / "old" / "checkpoints" / "last.pt"
    ckpt = torch.load(last, weights_only=True)
    ckpt["config"].pop("history")  # as written before observation history was added
    torch.save(ckpt, last)
    result = run_train(*train_args(store_path, tmp_path / "old", 20, "--resume"))
    assert result.exit_code == 0, result.output
    # a real change of model is still refused
    other = run_train(*train_args(store_path, tmp_path / "old", 30, "--resume", "--preset", "quick-h3"))
    assert other.exit_code == 2 and "another model config" in other.output


def test_two_process_gloo_ddp(store_path, tmp_path):
    torchrun = shutil.which("torchrun") or pytest.skip("torchrun not on PATH")
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    cmd = [torchrun, "--standalone", "--nproc-per-node", "2", str(ROOT / "train.py"),  # standalone: a free port
           *map(str, train_args(store_path, tmp_path / "ddp", 4, "--eval-every", 4, "--checkpoint-every", 4))]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    ckpt = torch.load(tmp_path / "ddp" / "checkpoints" / "last.pt", weights_only=True)
    assert ckpt["step"] == 4 and ckpt["run"]["world_size"] == 2 and len(ckpt["rng"]) == 2
    assert not torch.equal(ckpt["rng"][0]["torch"], ckpt["rng"][1]["torch"])  # ranks draw differently


# --- errors -------------------------------------------------------------------------------------
def test_unknown_modality_is_a_usage_error(store_path, tmp_path):
    result = run_train("--data", store_path, "--modalities", "cam,smell", "--out", tmp_path / "r")
    assert result.exit_code == 2 and "unknown modality 'smell'" in result.output


def test_modality_the_store_lacks_names_what_it_has(store_path, tmp_path):
    result = run_train("--data", store_path, "--modalities", "cam,digit", "--out", tmp_path / "r")
    assert result.exit_code == 2
    assert "has no digit_left, digit_right" in result.output and "skin" in result.output


def test_empty_store_is_a_usage_error(tmp_path):
    EpisodeStore.create(tmp_path / "empty.zarr", task="plug")
    result = run_train("--data", tmp_path / "empty.zarr", "--modalities", "cam", "--out", tmp_path / "r")
    assert result.exit_code == 2 and "holds no episodes" in result.output


def test_help_lists_the_presets():
    result = CliRunner().invoke(train.app, ["--help"])
    assert result.exit_code == 0
    for name in visk.PRESETS:
        assert f"{name}:" in result.output
