"""The tactile streams through the real env: shapes, rates and same-seed determinism."""
import numpy as np

import schema
from sim import make_env

DOWN = np.array([0, 0, -0.004, 0, 0, 0, 1.0])


def rollout(sensors, seed=3, steps=3):
    env = make_env("plug", sensors=sensors, camera_hz=10)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for _ in range(steps):
        out.append(env.step(DOWN)[0])
    env.close()
    return out


def test_digit_stream_shapes_and_determinism():
    a, b = rollout(("digit",)), rollout(("digit",))
    for obs in a:
        for d in schema.DIGITS:
            assert obs[d].shape == (1,) + schema.DIGIT_SHAPE and obs[d].dtype == np.uint8
            assert obs[d].shape == schema.data_keys(("digit",), camera_hz=10)[d][0]  # what a store expects
        assert "skin" not in obs
    for oa, ob in zip(a, b):
        for key in oa:
            np.testing.assert_array_equal(oa[key], ob[key])


def test_skin_stream_at_100_hz_is_deterministic_and_feels_the_grasp():
    a, b = rollout(("skin",)), rollout(("skin",))
    for obs in a:
        assert obs["skin"].shape == (schema.window(schema.SKIN_HZ), schema.SKIN_DIM)
    np.testing.assert_array_equal(np.stack([o["skin"] for o in a]), np.stack([o["skin"] for o in b]))
    # The grasped plug dents the skin: the reading differs from an empty gripper's.
    env = make_env("plug", sensors=("skin",), camera_hz=0)
    env.reset(seed=3)
    from sim.skin import SkinModel

    empty = SkinModel(instance=0, noise=False).read(np.zeros((0, 5)))
    assert np.abs(a[0]["skin"][-1] - empty).max() > 50.0


def test_holding_still_keeps_the_skin_at_its_reset_reading():
    """Every 10 ms sample reads one instant's contacts, so a still grasp reads as the reset snapshot
    (up to noise) whatever number of physics steps its interval spans."""
    env = make_env("plug", sensors=("skin",), camera_hz=0)
    obs, _ = env.reset(seed=3)
    rest = obs["skin"][-1]
    for _ in range(3):
        obs = env.step(np.array([0, 0, 0, 0, 0, 0, 1.0]))[0]
        assert np.abs(obs["skin"] - rest).max() < 25.0  # noise is 1.5 / 2.5 uT rms; contacts change 100s
