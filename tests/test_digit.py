"""DIGIT model with a real PyBullet sphere pressed into a virtual gel plane (no robot)."""
import numpy as np
import pybullet as p
import pytest

from schema import DIGIT_NATIVE_SHAPE, DIGIT_SHAPE
from sim.digit import DigitModel, DigitParams, digit_image, gel_penetration, resize_for_policy

RADIUS = 0.006  # m
GEL_POS = np.array([0.1, -0.2, 0.3])  # anywhere in the world
IDENTITY = [0, 0, 0, 1]


@pytest.fixture
def world():
    client = p.connect(p.DIRECT)
    shape = p.createCollisionShape(p.GEOM_SPHERE, radius=RADIUS, physicsClientId=client)
    sphere = p.createMultiBody(0, shape, basePosition=[0, 0, 5], physicsClientId=client)
    yield client, sphere
    p.disconnect(client)


def press(client, sphere, x_mm, y_mm, depth_mm, rot=np.eye(3)):
    """Put the sphere so that it reaches depth_mm past the gel surface at gel point (x_mm, y_mm)."""
    local = np.array([x_mm, y_mm, RADIUS * 1e3 - depth_mm]) * 1e-3
    p.resetBasePositionAndOrientation(sphere, (GEL_POS + rot @ local).tolist(), IDENTITY, physicsClientId=client)


def blob(img, background):
    """Pixels that differ clearly from the background, and their centroid in gel mm (x right, y up)."""
    mask = np.abs(img.astype(float) - background).sum(-1) > 30
    rows, cols = np.nonzero(mask)
    h, w = mask.shape
    params = DigitParams()
    x = ((cols.mean() + 0.5) / w - 0.5) * params.view_w_mm
    y = (0.5 - (rows.mean() + 0.5) / h) * params.view_h_mm
    return mask, np.array([x, y])


def test_no_contact_gives_the_background_up_to_noise(world):
    client, sphere = world
    press(client, sphere, 0, 0, -3.0)  # 3 mm off the gel
    assert not gel_penetration(client, GEL_POS, IDENTITY).any()
    background = digit_image(np.zeros((4, 4))).astype(float)
    img = DigitModel(seed=1).read_native(client, GEL_POS, IDENTITY)
    assert img.shape == DIGIT_NATIVE_SHAPE and img.dtype == np.uint8
    diff = img - background
    assert abs(diff.mean()) < 0.5 and diff.std() == pytest.approx(DigitParams().noise_std, rel=0.1)


def test_penetration_depth_and_footprint_match_the_sphere(world):
    client, sphere = world
    depth = 1.0
    press(client, sphere, 0, 0, depth)
    pen = gel_penetration(client, GEL_POS, IDENTITY)
    params = DigitParams()
    assert pen.max() == pytest.approx(depth, abs=0.05)
    cell_mm2 = params.view_w_mm / params.rays[1] * params.view_h_mm / params.rays[0]
    area = np.pi * (2 * RADIUS * 1e3 * depth - depth**2)  # spherical cap footprint
    assert (pen > 0).sum() * cell_mm2 == pytest.approx(area, rel=0.2)


@pytest.mark.parametrize("x_mm, y_mm", [(0, 0), (4, 0), (-5, 2.5), (2, -4)])
def test_blob_centroid_follows_the_contact_point(world, x_mm, y_mm):
    client, sphere = world
    press(client, sphere, x_mm, y_mm, 0.8)
    img = digit_image(gel_penetration(client, GEL_POS, IDENTITY))
    _, centre = blob(img, digit_image(np.zeros((4, 4))).astype(float))
    assert centre == pytest.approx([x_mm, y_mm], abs=0.7)


def test_blob_area_grows_with_depth(world):
    client, sphere = world
    background = digit_image(np.zeros((4, 4))).astype(float)
    areas = []
    for depth in (0.2, 0.5, 1.0, 1.6):
        press(client, sphere, 1, 1, depth)
        mask, _ = blob(digit_image(gel_penetration(client, GEL_POS, IDENTITY), np.random.default_rng(0)), background)
        areas.append(mask.sum())
    assert np.all(np.diff(areas) > 0), areas


def test_a_rotated_gel_sees_the_same_dent_and_quaternion_equals_matrix(world):
    client, sphere = world
    press(client, sphere, 2, -1, 0.7)
    straight = gel_penetration(client, GEL_POS, IDENTITY)
    quat = p.getQuaternionFromEuler([0.4, -1.1, 2.0])
    rot = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
    press(client, sphere, 2, -1, 0.7, rot)
    assert gel_penetration(client, GEL_POS, quat) == pytest.approx(straight, abs=0.02)
    assert gel_penetration(client, GEL_POS, rot) == pytest.approx(straight, abs=0.02)


def test_ignored_bodies_do_not_show(world):
    client, sphere = world
    press(client, sphere, 0, 0, 0.8)
    alone = gel_penetration(client, GEL_POS, IDENTITY)
    # a finger pad 3.5 mm thick whose front face is the gel surface: the rays start behind it and cross it
    pad = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.02, 0.02, 0.00175], physicsClientId=client)
    finger = p.createMultiBody(0, pad, basePosition=(GEL_POS - [0, 0, 0.00175]).tolist(), physicsClientId=client)
    assert gel_penetration(client, GEL_POS, IDENTITY).min() == DigitParams().max_pen_mm  # the pad fills the view
    # Bullet resolves a sphere to ~0.1 mm, a little differently from each ray start
    assert gel_penetration(client, GEL_POS, IDENTITY, ignore_body_ids=(finger,)) == pytest.approx(alone, abs=0.15)


def test_policy_frames_and_determinism(world):
    client, sphere = world
    press(client, sphere, 0, 0, 0.5)
    a, b = DigitModel(seed=3), DigitModel(seed=3)
    frame = a.read(client, GEL_POS, IDENTITY)
    assert frame.shape == DIGIT_SHAPE and frame.dtype == np.uint8
    assert np.array_equal(frame, b.read(client, GEL_POS, IDENTITY))
    assert not np.array_equal(frame, a.read(client, GEL_POS, IDENTITY))  # fresh noise each frame
    a.reset(3)
    assert np.array_equal(frame, a.read(client, GEL_POS, IDENTITY))
    assert resize_for_policy(np.zeros(DIGIT_NATIVE_SHAPE, np.uint8)).shape == DIGIT_SHAPE


def test_bad_inputs_raise_clear_errors(world):
    client, _ = world
    with pytest.raises(ValueError, match="penetration_mm"):
        digit_image(np.zeros(5))
    with pytest.raises(ValueError, match="uint8"):
        resize_for_policy(np.zeros((240, 320, 3)))
    with pytest.raises(ValueError, match="gel_rot"):
        gel_penetration(client, GEL_POS, [1, 0, 0])
    with pytest.raises(ValueError, match="gel_pos"):
        gel_penetration(client, [0, 0], IDENTITY)
