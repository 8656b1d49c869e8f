import numpy as np
import pytest

from schema import SKIN_DIM
from sim.probe import dipped, held_press, labels, leave_one_out, main, probe, record, skin_features
from sim.tasks.plug import PlugTask


def test_labels_leave_light_touches_out():
    pressed, scored = labels([0.0, 0.3, 1.0, 2.0, 2.5, 12.0])
    assert pressed.tolist() == [False, False, False, False, True, True]
    assert scored.tolist() == [True, True, False, False, True, True]


def test_skin_features_signed_change_log_size_and_log_shake_per_chip():
    base = np.full(SKIN_DIM, 100.0)
    skin = np.tile(base, (3, 10, 1))
    skin[1, :, :3] += (3.0, 4.0, 0.0)  # chip 0 (centre) moves 5 uT, steadily; the others not at all
    skin[2, ::2, 3:6] += (0.0, 0.0, 8.0)  # chip 1 shakes by 8 uT within the step: a 4 uT mean change
    f = skin_features(skin, base)
    assert f.shape == (3, SKIN_DIM + 10)
    assert np.allclose(f[0], 0.0)
    assert np.allclose(f[1, :3], (3.0, 4.0, 0.0)) and np.allclose(f[1, SKIN_DIM], np.log1p(5.0))
    assert np.allclose(f[1, SKIN_DIM + 1:], 0.0)  # a steady change does not shake
    assert np.allclose(f[2, SKIN_DIM + 1], np.log1p(4.0)) and np.allclose(f[2, SKIN_DIM + 6], np.log1p(8.0))
    assert np.allclose(np.delete(f[2, SKIN_DIM + 5:], 1), 0.0)


def test_probe_scores_only_labelled_steps():
    rng = np.random.default_rng(0)

    def episode(n=200):
        y = rng.random(n) < 0.5
        x = rng.normal(size=(n, 2)) + 4.0 * y[:, None]
        scored = rng.random(n) < 0.8
        x[~scored] = -x[~scored]  # the unscored steps contradict the rule: counted, they would sink the score
        return {"x": x, "y": y, "scored": scored}

    eps = [episode() for _ in range(4)]
    acc = probe(eps[:3], eps[3:], "x", lambda e: (e["y"], e["scored"]))
    assert acc > 0.95
    one_class = [dict(e, y=np.zeros(200, bool)) for e in eps]
    assert np.isnan(probe(one_class[:3], one_class[3:], "x", lambda e: (e["y"], e["scored"])))


def test_recorded_plug_episode_skin_feels_pressing():
    # one short plug episode through the real physics and skin model: touch, search, insert
    runs = [record("plug", episodes=1, seed=1001)[0] for _ in range(2)]
    ep = runs[0]
    n = len(ep["phase"])
    assert ep["skin"].shape == (n, SKIN_DIM + 10) and ep["force"].shape == (n,) and len(ep["proprio"]) == n
    assert ep["offset"].shape == (n, 2) and ep["depth"][-1] > 0.01  # the pins' offset and depth are recorded
    pressed, scored = labels(ep["force"])
    free = scored & ~pressed
    assert pressed.sum() > 5 and free.sum() > 5
    assert np.median(ep["change"][pressed]) > 5 * np.median(ep["change"][free])
    assert np.array_equal(runs[0]["skin"], runs[1]["skin"])  # same seed, same episode


def test_cli_rejects_too_few_episodes():
    with pytest.raises(SystemExit, match="--episodes must be >= 2"):
        main(["--task", "plug", "--episodes", "1"])


def test_held_press_rests_the_blades_on_the_chamfer_off_their_aim_axis():
    """The no-touch expert aimed off the slots along fixture x, then y: the pins end on a chamfer's slope, on the
    side they were aimed at (a press held in place slides them in a little, not home)."""
    r = held_press("plug", trials=2, seed=1000)
    assert r["skin"].shape == (2, SKIN_DIM) and r["offset"].shape == (2, 2) and list(r["axis"]) == [0, 1]
    band = dipped("plug")
    for i, axis in enumerate(r["axis"]):
        assert band[0] < r["depth"][i] < band[1], r["depth"][i]
        assert 0.5e-3 < abs(r["offset"][i, axis]) < PlugTask.lead_in + 0.5e-3


def test_leave_one_out_scores_a_separable_direction_perfectly_and_noise_near_chance():
    rng = np.random.default_rng(0)
    y = np.arange(40) % 2 == 0
    x = rng.normal(size=(40, 3)) + 4.0 * y[:, None]
    assert leave_one_out(x, y) == 1.0
    assert 0.2 < leave_one_out(rng.normal(size=(40, 3)), y) < 0.8


def test_cli_held_press_needs_a_task_with_lead_ins_and_enough_trials():
    with pytest.raises(SystemExit, match=r"lead-ins \(plug, usb\)"):
        main(["--task", "card", "--held-press", "10"])
    with pytest.raises(SystemExit, match="--held-press must be >= 8"):
        main(["--task", "plug", "--held-press", "3"])
