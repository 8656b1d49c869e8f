"""AnySkin model: the dipole field against an independent closed form, then the skin's physics and readout."""
import numpy as np
import pytest

from schema import SKIN_CHIPS, SKIN_DIM
from sim.skin import SkinModel, SkinParams, dipole_field

CHIP = {name: i for i, name in enumerate(SKIN_CHIPS)}
NONE = np.zeros((0, 5))


def closed_form(m, pos, pt):
    """One dipole, written independently: B = mu0 / (4 pi r^3) * (3 (m . r_hat) r_hat - m)."""
    r = pt - pos
    d = np.linalg.norm(r)
    r_hat = r / d
    return 4e-7 * np.pi / (4 * np.pi * d**3) * (3 * np.dot(m, r_hat) * r_hat - m)


def per_chip(reading):
    return np.asarray(reading, dtype=float).reshape(len(SKIN_CHIPS), 3)


def in_plane(d):
    return np.hypot(d[:, 0], d[:, 1])


def delta(model, contacts, base=NONE):
    return per_chip(model.read(np.asarray(contacts, float))) - per_chip(model.read(np.asarray(base, float)))


def patch(normal, shear_x=0.0, shear_y=0.0, half=6.0, cx=0.0, cy=0.0):
    """The four corners of a square contact patch sharing the forces equally (as the simulator passes them)."""
    corners = [(sx, sy) for sx in (-1, 1) for sy in (-1, 1)]
    return np.array([[cx + sx * half, cy + sy * half, normal / 4, shear_x / 4, shear_y / 4] for sx, sy in corners])


# --- dipole_field -------------------------------------------------------------------

def test_dipole_field_matches_closed_form():
    rng = np.random.default_rng(1)
    m, pos, pts = rng.normal(size=(7, 3)), rng.normal(size=(7, 3)) * 1e-3, rng.normal(size=(11, 3)) * 1e-2
    got = dipole_field(m, pos, pts)
    want = np.array([sum(closed_form(m[j], pos[j], p) for j in range(7)) for p in pts])
    assert np.max(np.linalg.norm(got - want, axis=1) / np.linalg.norm(want, axis=1)) < 1e-9


def test_on_axis_field_is_twice_equatorial_and_falls_as_r_cubed():
    m = np.array([[0.0, 0.0, 1e-3]])
    at = lambda p: dipole_field(m, np.zeros((1, 3)), np.array([p]))[0]
    d = 4e-3
    axis, equator = at([0, 0, d]), at([d, 0, 0])
    assert axis[2] == pytest.approx(4e-7 * np.pi * 1e-3 / (2 * np.pi * d**3), rel=1e-12)
    assert axis[2] == pytest.approx(-2 * equator[2], rel=1e-12)
    direction = np.array([0.3, -0.5, 0.8])
    ratio = at(2 * d * direction) / at(d * direction)
    assert ratio == pytest.approx(np.full(3, 1 / 8), rel=1e-12)


def test_dipole_fields_superpose():
    rng = np.random.default_rng(2)
    m, pos, pts = rng.normal(size=(6, 3)), rng.normal(size=(6, 3)), rng.normal(size=(4, 3)) + 5
    both = dipole_field(m, pos, pts)
    assert both == pytest.approx(dipole_field(m[:2], pos[:2], pts) + dipole_field(m[2:], pos[2:], pts), rel=1e-12)


def test_dipole_field_rejects_bad_shapes():
    with pytest.raises(ValueError, match="shape"):
        dipole_field(np.zeros((2, 2)), np.zeros((2, 3)), np.zeros((1, 3)))
    with pytest.raises(ValueError, match="moments"):
        dipole_field(np.zeros((2, 3)), np.zeros((3, 3)), np.ones((1, 3)))
    with pytest.raises(ValueError, match="singular"):
        dipole_field(np.ones((1, 3)), np.zeros((1, 3)), np.zeros((1, 3)))


# --- the skin -----------------------------------------------------------------------

def test_reading_shape_dtype_and_rest_field_in_millitesla():
    r = SkinModel(noise=False).read(NONE)
    assert r.shape == (SKIN_DIM,) and r.dtype == np.float32
    magnitude = np.linalg.norm(per_chip(r), axis=1)
    assert np.all((magnitude > 1000) & (magnitude < 10000)), magnitude


def test_centred_press_changes_centre_bz_by_tens_to_hundreds_of_microtesla():
    d = delta(SkinModel(noise=False), [[0, 0, 1.0, 0, 0]])
    assert 20 < abs(d[CHIP["centre"], 2]) < 1000
    assert abs(d[CHIP["centre"], 2]) == np.abs(d).max()


def test_centred_press_changes_the_four_neighbours_alike():
    d = delta(SkinModel(noise=False), [[0, 0, 2.0, 0, 0]])
    ring = [CHIP[c] for c in ("left", "right", "up", "down")]
    assert abs(d[ring[0], 2]) > 5 and in_plane(d)[ring[0]] > 5
    assert d[ring, 2] == pytest.approx(np.full(4, d[ring[0], 2]), rel=1e-6)
    assert in_plane(d)[ring] == pytest.approx(np.full(4, in_plane(d)[ring[0]]), rel=1e-6)


def test_each_chip_reports_x_y_in_its_mounted_rotation():
    # A uniform field change (Earth's field seen from a turned finger) must appear rotated into each chip.
    model, p = SkinModel(noise=False), SkinParams()
    turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # 90 deg about z
    change = per_chip(model.read(NONE, finger_rot=turn)) - per_chip(model.read(NONE))
    pad_change = turn @ np.array(p.earth_ut) - np.array(p.earth_ut)
    for i, deg in enumerate(p.chip_rot_deg):
        a = np.deg2rad(deg)
        chip_axes = np.array([[np.cos(a), np.sin(a), 0], [-np.sin(a), np.cos(a), 0], [0, 0, 1]])
        assert change[i] == pytest.approx(chip_axes @ pad_change, abs=1e-3)


def test_press_over_a_chip_changes_that_chip_most():
    model = SkinModel(noise=False)
    for name, (x, y) in {"left": (-7, 0), "up": (0, 7), "right": (7, 0)}.items():
        d = delta(model, [[x, y, 1.0, 0, 0]])
        assert np.argmax(np.linalg.norm(d, axis=1)) == CHIP[name]


def test_response_grows_monotonically_then_saturates():
    model = SkinModel(noise=False)
    forces = np.array([0.25, 0.5, 1, 2, 4, 8, 16, 32, 64])
    dz = np.array([-delta(model, [[0, 0, f, 0, 0]])[CHIP["centre"], 2] for f in forces])
    assert np.all(np.diff(dz) > 0)
    slope_low = dz[1] / forces[1]
    slope_high = (dz[-1] - dz[-2]) / (forces[-1] - forces[-2])
    assert slope_high < 0.01 * slope_low


def test_opposite_shear_gives_opposite_in_plane_changes():
    model = SkinModel(noise=False)
    press = [[0, 0, 2.0, 0, 0]]
    plus = delta(model, [[0, 0, 2.0, 0.5, 0]], press)[:, :2].ravel()
    minus = delta(model, [[0, 0, 2.0, -0.5, 0]], press)[:, :2].ravel()
    assert np.linalg.norm(plus) > 50
    assert np.dot(plus, minus) < -0.95 * np.linalg.norm(plus) * np.linalg.norm(minus)


@pytest.mark.parametrize("axis", [0, 1])
def test_a_two_newton_shear_change_in_a_grasp_is_far_above_noise(axis):
    # Pinch grasp: the normal (grip) force is fixed; touching the world changes the pad shear 0.3 -> 2.3 N.
    model, p = SkinModel(noise=False), SkinParams()
    shear = np.zeros(2)
    shear[axis] = 0.3
    free = patch(20.0, *shear)
    shear[axis] = 2.3
    d = delta(model, patch(20.0, *shear), free)
    noise = np.array([p.noise_xy_ut, p.noise_xy_ut, p.noise_z_ut])
    chips_far_above_noise = np.sum(np.max(np.abs(d) / noise, axis=1) > 5)
    assert chips_far_above_noise >= 3 and np.abs(d).max() > 20


def test_patch_is_the_sum_of_its_points_and_regripping_repeats_the_reading():
    model = SkinModel(noise=False)
    grip = patch(16.0, 0.3, 0.0)
    first = model.read(grip)
    assert model.read(grip[::-1]) == pytest.approx(first, abs=1e-3)  # order of the points does not matter
    model.read([[5, 5, 30.0, 3, 3]])
    assert np.array_equal(model.read(grip), first)
    # well-separated light contacts superpose (in the linear range the changes add)
    a, b = [[-7, 0, 0.2, 0.1, 0]], [[7, 0, 0.2, 0, 0.1]]
    both = delta(model, a + b)
    assert both == pytest.approx(delta(model, a) + delta(model, b), abs=0.05 * np.abs(both).max())


def test_two_instances_differ_at_rest_but_respond_alike():
    one, two = SkinModel(instance=1, noise=False), SkinModel(instance=2, noise=False)
    assert np.abs(one.read(NONE) - two.read(NONE)).max() > 50
    rng = np.random.default_rng(0)
    contacts = [
        [[*rng.uniform(-8, 8, 2), rng.uniform(0.2, 3), *rng.uniform(-1, 1, 2)]] for _ in range(40)
    ] + [patch(rng.uniform(8, 25), *rng.uniform(-2, 2, 2), cx=rng.uniform(-2, 2)) for _ in range(10)]
    r1 = np.concatenate([delta(one, c).ravel() for c in contacts])
    r2 = np.concatenate([delta(two, c).ravel() for c in contacts])
    assert np.corrcoef(r1, r2)[0, 1] >= 0.9


def test_instances_are_deterministic_and_zero_is_nominal():
    assert np.array_equal(SkinModel(instance=3, noise=False).read(NONE), SkinModel(instance=3, noise=False).read(NONE))
    nominal = per_chip(SkinModel(instance=0, noise=False).read(NONE))
    assert nominal[CHIP["left"], 2] == pytest.approx(nominal[CHIP["right"], 2], rel=1e-6)
    with pytest.raises(ValueError, match="instance"):
        SkinModel(instance=-1)


# --- readout ------------------------------------------------------------------------

def test_noise_statistics_match_the_configured_values():
    p = SkinParams()
    clean = SkinModel(noise=False).read(NONE)
    model = SkinModel(noise=True, seed=5)
    reads = np.array([model.read(NONE) for _ in range(4000)], dtype=float)
    want = np.tile([p.noise_xy_ut, p.noise_xy_ut, p.noise_z_ut], len(SKIN_CHIPS))
    assert reads.std(0) == pytest.approx(want, rel=0.1)
    assert np.abs(reads.mean(0) - clean).max() < 0.3
    lsb = np.tile([p.lsb_xy_ut, p.lsb_xy_ut, p.lsb_z_ut], len(SKIN_CHIPS))
    steps = reads / lsb
    assert np.abs(steps - np.round(steps)).max() < 1e-3  # quantised to whole LSBs (float32 rounding aside)


def test_drift_is_a_random_walk_with_the_configured_rate():
    p = SkinParams()
    t_end, diffs = 100.0, []
    for seed in range(300):
        model = SkinModel(noise=True, seed=seed)
        start = model.read(NONE, t=0.0)
        diffs.append(model.read(NONE, t=t_end) - start)
    want = np.sqrt(p.drift_ut_per_sqrt_s**2 * t_end + 2 * np.array([p.noise_xy_ut, p.noise_xy_ut, p.noise_z_ut]) ** 2)
    assert np.array(diffs).std(0).reshape(-1, 3).mean(0) == pytest.approx(want, rel=0.1)
    with pytest.raises(ValueError, match="backwards"):
        model.read(NONE, t=1.0)


def test_same_seed_same_noise_and_reset_restarts_it():
    a, b = SkinModel(seed=7), SkinModel(seed=7)
    first = [a.read(NONE, t=0.01 * i) for i in range(5)]
    assert all(np.array_equal(x, b.read(NONE, t=0.01 * i)) for i, x in enumerate(first))
    assert not np.array_equal(first[1], SkinModel(seed=8).read(NONE, t=0.0))
    a.reset(7)
    assert all(np.array_equal(x, a.read(NONE, t=0.01 * i)) for i, x in enumerate(first))


def test_saturation_clips_to_the_sensor_range():
    p = SkinParams(br_t=0.2)
    r = per_chip(SkinModel(noise=False, params=p).read(NONE))
    assert np.abs(r[:, :2]).max() <= p.range_xy_ut and np.abs(r[:, 2]).max() == pytest.approx(p.range_z_ut)


@pytest.mark.parametrize(
    "contacts, match",
    [(np.zeros((2, 4)), "shape"), ([[0, 0, -1.0, 0, 0]], "normal force"), ([[0, np.nan, 1.0, 0, 0]], "NaN")],
)
def test_bad_contacts_raise_clear_errors(contacts, match):
    with pytest.raises(ValueError, match=match):
        SkinModel(noise=False).read(contacts)
    with pytest.raises(ValueError, match="3x3"):
        SkinModel(noise=False).read(NONE, finger_rot=np.eye(4))
