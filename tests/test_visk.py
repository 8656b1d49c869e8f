"""The policy module: shapes, normalisation, checkpoints, ensembling and the Runner."""
import itertools
import math

import numpy as np
import pytest
import torch

import schema
import visk

CAMERA_SETS = [m for r in range(1, 6) for m in itertools.combinations(schema.MODALITIES, r)
               if "cam" in m or "wrist" in m]


def fake_obs(policy, batch, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = {k: torch.rand(batch, 3, 128, 128, generator=g) for k in policy.cameras + policy.digits}
    obs[schema.SKIN] = torch.randn(batch, schema.SKIN_DIM, generator=g) * 50
    obs["proprio"] = torch.rand(batch, schema.PROPRIO_DIM, generator=g)
    return obs


def frame_obs(keys, seed=0):
    rng = np.random.default_rng(seed)
    obs = {k: rng.integers(0, 256, schema.IMAGE_SHAPE, dtype=np.uint8) for k in keys if k in schema.CAMERAS + schema.DIGITS}
    obs[schema.SKIN] = (3000 + rng.normal(0, 50, schema.SKIN_DIM)).astype(np.float32)
    obs["proprio"] = rng.random(schema.PROPRIO_DIM).astype(np.float32)
    return obs


@pytest.mark.parametrize("modalities", CAMERA_SETS, ids=lambda m: "+".join(m))
def test_every_modality_combination_gives_a_chunk(modalities):
    torch.manual_seed(0)
    policy = visk.Policy(visk.make_config("quick", modalities))
    n_tokens = len(schema.modality_keys(modalities)) + 1
    assert policy.trunk.pos.shape[1] == n_tokens
    out = policy(fake_obs(policy, 2))
    assert out.shape == (2, schema.CHUNK, schema.ACTION_DIM)
    assert torch.isfinite(out).all() and out.abs().max() <= 1


def test_history_policy_reads_every_step_of_its_history():
    torch.manual_seed(0)
    config = visk.make_config("quick-h3", "cam,wrist,skin")
    policy = visk.Policy(config).eval()
    assert policy.trunk.pos.shape[1] == 3 * 5 + 1
    steps = [fake_obs(policy, 2, seed=s) for s in range(3)]
    obs = {k: torch.stack([s[k] for s in steps], dim=1) for k in steps[0]}
    out = policy(obs)
    assert out.shape == (2, schema.CHUNK, schema.ACTION_DIM)
    older = {k: v.clone() for k, v in obs.items()}
    older[schema.SKIN][:, 0] += 300  # only the oldest step's skin
    assert not torch.allclose(policy(older), out)
    # a checkpoint config from before the history field still builds the one-step policy
    old = {k: v for k, v in visk.make_config("quick", "cam").items() if k != "history"}
    assert visk.Policy(old).history == 1


def test_rows_built_under_one_seed_share_their_common_weights():
    """Vision-only and ViSk of one seed are a matched pair: only the skin encoder (and the trunk's
    position rows past the inputs they share) tell them apart at the start of training."""
    built = {}
    for modalities in ("cam,wrist", "cam,wrist,skin", "cam,wrist,skin,proprio"):
        torch.manual_seed(0)
        built[modalities] = visk.Policy(visk.make_config("quick", modalities)).state_dict()
    vision, visk_row, with_proprio = built.values()
    for other in (visk_row, with_proprio):
        common = [k for k in vision if k != "trunk.pos"]
        assert all(torch.equal(vision[k], other[k]) for k in common)
        assert torch.equal(vision["trunk.pos"][:, :2], other["trunk.pos"][:, :2])  # cam, wrist slots
    assert torch.equal(visk_row["skin_encoder.0.weight"], with_proprio["skin_encoder.0.weight"])
    torch.manual_seed(1)
    assert not torch.equal(visk.Policy(visk.make_config("quick", "cam,wrist")).state_dict()["trunk.inp.weight"],
                           vision["trunk.inp.weight"])


def test_paper_preset_has_the_reference_size():
    policy = visk.Policy(visk.make_config("paper", "cam,wrist,skin"))
    count = lambda m: sum(p.numel() for p in m.parameters())
    assert 7.5e6 < count(policy) < 8.5e6  # the authors' 7.93 M
    assert 0.95e6 < count(policy.camera_encoder) < 1.0e6  # their 0.98 M


def test_bad_config_names_what_is_allowed():
    with pytest.raises(ValueError, match="allowed: paper, quick"):
        visk.make_config("huge", "cam")
    with pytest.raises(ValueError, match="allowed: raw, first"):
        visk.make_config("quick", "cam,digit", digit_mode="median")
    with pytest.raises(ValueError, match="unknown modality 'sound'"):
        visk.make_config("quick", "cam,sound")


def test_skin_baseline_is_the_median_of_the_first_five_readings():
    readings = np.arange(8 * 15, dtype=np.float32).reshape(8, 15)
    readings[1] += 1000  # an outlier the median ignores
    baseline = visk.skin_baseline(readings)
    assert baseline.shape == (15,)
    assert baseline[0] == 45.0  # median of 0, 1015, 30, 45, 60; readings after the fifth do not count
    readings[5:] = 1e6
    np.testing.assert_array_equal(visk.skin_baseline(readings), baseline)


def test_skin_scale_floors_quiet_channels_and_shares_x_and_y():
    rng = np.random.default_rng(0)
    data = rng.normal(0, 1, (20000, 5, 3)) * np.array([10.0, 1.0, 1.0])  # 3 sigma: 30, 3, 3 uT: all floored
    data[:, 0] *= np.array([10.0, 100.0, 20.0])  # chip 0: 3 sigma x 300, y 300, z 60
    scale = visk.skin_scale(data.reshape(-1, 15)).reshape(5, 3)
    np.testing.assert_allclose(scale[0], [300, 300, 100], rtol=0.03)
    np.testing.assert_allclose(scale[1:], 100.0)


def test_normalisation_lives_in_the_checkpoint(tmp_path):
    torch.manual_seed(0)
    policy = visk.Policy(visk.make_config("quick", "cam,skin,proprio"))
    policy.set_stats({"action_centre": np.full(7, 0.3), "action_half_range": np.full(7, 0.01),
                      "proprio_mean": np.ones(schema.PROPRIO_DIM), "proprio_std": np.full(schema.PROPRIO_DIM, 2.0), "skin_scale": np.full(15, 250.0)})
    path = tmp_path / "p.pt"
    torch.save({"config": policy.config, "model": policy.state_dict()}, path)
    loaded = visk.load_policy(path)
    obs = fake_obs(policy, 3)
    policy.eval()
    torch.testing.assert_close(loaded.predict(obs), policy.predict(obs))
    assert loaded.config == policy.config
    assert torch.all(loaded.skin_scale == 250.0)
    # predictions land inside the action range the stats describe
    assert torch.all((loaded.predict(obs) - 0.3).abs() <= 0.01 + 1e-6)


def test_loss_ignores_padded_slots():
    torch.manual_seed(0)
    policy = visk.Policy(visk.make_config("quick", "cam")).eval()
    obs = fake_obs(policy, 2)
    actions = torch.zeros(2, schema.CHUNK, schema.ACTION_DIM)
    mask = torch.ones(2, schema.CHUNK)
    mask[:, 5:] = 0
    junk = actions.clone()
    junk[:, 5:] = 1e6  # whatever sits past an episode's end must not matter
    predicted = policy(obs)
    assert policy.loss(predicted, actions, mask).item() == pytest.approx(policy.loss(predicted, junk, mask).item())
    assert policy.loss(predicted, junk, mask).item() <= 1  # Tanh outputs vs zero targets


# --- ensembling: hand-computed cases --------------------------------------------------------
def chunk_of(value, step=0.0):
    """A chunk whose slot j holds value + step * j in every action dimension."""
    return np.full((schema.CHUNK, schema.ACTION_DIM), value) + step * np.arange(schema.CHUNK)[:, None]


def test_ensemble_first_step_is_the_first_prediction():
    ens = visk.TemporalEnsemble()
    np.testing.assert_allclose(ens(chunk_of(1.0, 0.1)), 1.0)


def test_ensemble_weights_the_oldest_prediction_most():
    ens = visk.TemporalEnsemble(k=0.01)
    ens(chunk_of(1.0, 0.1))  # says 1.1 about step 1
    w_old, w_new = 1.0, math.exp(-0.01)
    np.testing.assert_allclose(ens(chunk_of(5.0)), (w_old * 1.1 + w_new * 5.0) / (w_old + w_new))


def test_ensemble_counts_a_genuinely_zero_action():
    ens = visk.TemporalEnsemble(k=0.01)
    ens(chunk_of(1.0))
    # testing `action != 0` (the originals) would drop the zero chunk and answer 1.0
    np.testing.assert_allclose(ens(chunk_of(0.0)), 1.0 / (1.0 + math.exp(-0.01)))


def test_ensemble_keeps_exactly_one_chunk_of_history_and_resets():
    k = 0.5
    ens = visk.TemporalEnsemble(k=k)
    for t in range(schema.CHUNK + 3):
        out = ens(chunk_of(float(t)))
    # at step t the candidates are chunks t-9 .. t (oldest first), weights exp(-k i)
    t = schema.CHUNK + 2
    values = np.arange(t - schema.CHUNK + 1, t + 1, dtype=float)
    w = np.exp(-k * np.arange(schema.CHUNK))
    np.testing.assert_allclose(out, (w @ values) / w.sum())
    ens.reset()
    np.testing.assert_allclose(ens(chunk_of(7.0)), 7.0)


# --- Runner ---------------------------------------------------------------------------------
def test_runner_subtracts_the_skin_baseline_taken_at_reset():
    torch.manual_seed(0)
    policy = visk.Policy(visk.make_config("quick", "cam,skin"))
    obs = frame_obs(policy.config["keys"])
    readings = obs[schema.SKIN] + np.random.default_rng(1).normal(0, 20, (5, 15)).astype(np.float32)
    runner = visk.Runner(policy)
    runner.reset(readings)
    a = runner.act(obs)
    assert a.shape == (schema.ACTION_DIM,) and a.dtype == np.float32
    # a skin whose rest value sits 2 mT higher, baselined at reset, gives the same action
    shifted = dict(obs, skin=obs[schema.SKIN] + 2000)
    runner.reset(readings + 2000)
    np.testing.assert_allclose(runner.act(shifted), a, atol=1e-5)
    # without a baseline the raw offset reaches the network and changes the action
    runner.reset(readings)
    assert not np.allclose(runner.act(shifted), a, atol=1e-5)


def test_runner_with_history_repeats_the_first_step_until_it_has_seen_enough():
    torch.manual_seed(0)
    policy = visk.Policy(visk.make_config("quick-h3", "cam,skin")).eval()
    frames = [frame_obs(policy.config["keys"], seed=s) for s in range(4)]
    runner = visk.Runner(policy, k=0.0)
    runner.reset(np.stack([frames[0][schema.SKIN]] * 5))
    inputs = [runner._inputs(f) for f in frames]

    def direct(steps):  # the chunk's first action for an explicit history, in data units
        obs = {k: torch.stack([inputs[i][k] for i in steps], dim=1) for k in inputs[0]}
        return policy.predict(obs)[0].numpy()

    np.testing.assert_allclose(runner.act(frames[0]), direct([0, 0, 0])[0], atol=1e-5)
    runner.act(frames[1])
    runner.act(frames[2])
    # k = 0 averages every past chunk's word on now equally; the newest sees steps 1, 2, 3
    words = [direct([0, 0, 0])[3], direct([0, 0, 1])[2], direct([0, 1, 2])[1], direct([1, 2, 3])[0]]
    np.testing.assert_allclose(runner.act(frames[3]), np.mean(words, axis=0), atol=1e-5)


def test_runner_without_readings_baselines_on_the_first_act():
    torch.manual_seed(0)
    policy = visk.Policy(visk.make_config("quick", "cam,skin"))
    obs = frame_obs(policy.config["keys"])
    runner = visk.Runner(policy)
    runner.reset(None)
    runner.act(obs)
    np.testing.assert_allclose(runner.baseline, obs[schema.SKIN])


def test_runner_digit_first_mode_sees_zero_at_the_first_step():
    torch.manual_seed(0)
    policy = visk.Policy(visk.make_config("quick", "cam,digit", digit_mode="first"))
    obs = frame_obs(policy.config["keys"])
    runner = visk.Runner(policy)
    inputs = runner._inputs(obs)
    assert torch.all(inputs["digit_left"] == 0) and inputs["digit_left"].shape == (1, 3, 128, 128)
    later = dict(obs, digit_left=np.zeros_like(obs["digit_left"]))
    assert torch.all(runner._inputs(later)["digit_left"] <= 0)  # darker than the first frame


def test_runner_names_missing_observations(tmp_path):
    policy = visk.Policy(visk.make_config("quick", "cam,wrist,skin"))
    path = tmp_path / "p.pt"
    torch.save({"config": policy.config, "model": policy.state_dict()}, path)
    runner = visk.Runner(str(path))
    obs = frame_obs(["cam1", "cam2", "cam3"])
    with pytest.raises(ValueError, match="observation lacks wrist"):
        runner.act(obs)
