"""The workcell: kinematics, control precision, grasp, contact, cameras, env API, determinism."""
import math

import numpy as np
import pybullet as p
import pytest

from schema import CAMERAS, IMAGE_SHAPE, PROPRIO_DIM, SKIN_HZ, CONTROL_HZ
from sim import make_env, robot
from sim.tasks.base import Task
from sim.world import LEAD_POS, TASK_CENTRE, Workcell, _limit_lead_pos, contact_rows, quat_to_matrix, \
    resolve_pinch

CX, CY = TASK_CENTRE
DOWN = (1.0, 0.0, 0.0, 0.0)  # TCP pointing down


def rpy_matrix(r, pi_, y):
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(pi_), math.sin(pi_), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def published_fk(q):
    """Flange pose from the xArm 7 joint origins as published (REFERENCE section 3), typed in here."""
    h = math.pi / 2
    origins = [((0, 0, 0.267), (0, 0, 0)), ((0, 0, 0), (-h, 0, 0)), ((0, -0.293, 0), (h, 0, 0)),
               ((0.0525, 0, 0), (h, 0, 0)), ((0.0775, -0.3425, 0), (h, 0, 0)), ((0, 0, 0), (h, 0, 0)),
               ((0.076, 0.097, 0), (-h, 0, 0))]
    t = np.eye(4)
    for (xyz, rpy), qi in zip(origins, q):
        joint = np.eye(4)
        joint[:3, :3] = rpy_matrix(*rpy) @ rpy_matrix(0, 0, qi)  # the joint turns about its local z
        joint[:3, 3] = xyz
        t = t @ joint
    return t


@pytest.fixture(scope="module")
def world():
    w = Workcell(sensors=("skin",), camera_hz=0)
    yield w
    w.close()


def _obj_in_tcp(w, body):
    tp, tq = w.tcp_pose()
    bp, bq = p.getBasePositionAndOrientation(body, physicsClientId=w.client)
    inv = p.invertTransform(tp.tolist(), tq.tolist())
    return np.array(p.multiplyTransforms(inv[0], inv[1], bp, bq)[0])


def test_forward_kinematics_matches_published_origins(world):
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = [rng.uniform(max(lo, -2.5), min(hi, 2.5)) for lo, hi in robot.JOINT_LIMITS]
        for j, qj in zip(world.robot["arm"], q):
            p.resetJointState(world.body, j, qj, physicsClientId=world.client)
        expected = published_fk(q)
        pos, quat = world.link_pose(world.robot["flange"])
        assert np.allclose(pos, expected[:3, 3], atol=1e-5)
        assert np.allclose(quat_to_matrix(quat), expected[:3, :3], atol=1e-6)
        tcp = expected[:3, 3] + expected[:3, :3] @ [0, 0, robot.TCP_OFFSET]
        assert np.allclose(world.tcp_pose()[0], tcp, atol=1e-5)
    world.reset_scene()


def test_ik_reaches_the_workspace(world):
    for x in (0.30, 0.45, 0.60):
        for y in (-0.25, 0.0, 0.25):
            for z, yaw in ((0.03, 0.0), (0.25, 0.6)):
                quat = p.getQuaternionFromEuler((math.pi, 0, yaw))
                q, err = robot.solve_ik(world.client, world.robot, [x, y, z], quat)
                assert err < 1e-3, (x, y, z, err)
                assert all(lo <= qi <= hi for qi, (lo, hi) in zip(q, robot.JOINT_LIMITS))
    with pytest.raises(ValueError, match="out of reach"):
        world.reset_robot((1.5, 0.0, 0.2), DOWN, opening=0.05)
    world.reset_scene()


def test_commanded_centimetre_moves_land_within_a_millimetre(world):
    world.reset_robot((CX, CY, 0.15), DOWN, opening=0.05)
    for delta in ((0.01, 0, 0), (0, -0.01, 0), (0, 0, 0.01)):
        start = world.tcp_pose()[0]
        world.step(list(delta) + [0, 0, 0, 0.3])
        world.step([0] * 6 + [0.3])
        assert np.linalg.norm(world.tcp_pose()[0] - start - delta) < 1e-3
    start_quat = world.tcp_pose()[1]
    world.step([0, 0, 0, 0, 0, 0.05, 0.3])
    world.step([0] * 6 + [0.3])
    turned = 2 * math.acos(min(1.0, abs(float(np.dot(world.tcp_pose()[1], start_quat)))))
    assert abs(turned - 0.05) < 0.005
    with pytest.raises(ValueError, match="7 finite numbers"):
        world.step([0.0] * 6)


def _friction_on_pads(w) -> np.ndarray:
    """World-frame friction force on both fingertips together (N), from contact_rows."""
    points = p.getContactPoints(physicsClientId=w.client)
    total = np.zeros(3)
    for tip in ("left_tip", "right_tip"):
        pos, quat = w.link_pose(w.robot[tip])
        rot = quat_to_matrix(quat).T
        r = contact_rows(points, (w.body, w.robot[tip]), pos, rot).rows
        total += rot.T @ [r[:, 3].sum(), r[:, 4].sum(), 0.0]
    return total


def test_grasp_holds_through_a_20cm_transport(world):
    world.reset_scene()
    world.reset_robot((0.35, -0.1, 0.15), DOWN, opening=0.06)
    box = world.add_box((0.01, 0.012, 0.02), (0.4, 0, 0.5), mass=0.1)
    world.grasp(box, (0.002, 0.0, 0.004), (0, 0, 0, 1), force=10.0)
    rows = world.pad_contacts()
    assert abs(rows[:, 2].sum() - 10.0) < 1.0  # the pad feels the grip force
    # Friction on both tips together carries the weight: the pads are dragged down by m g.
    assert _friction_on_pads(world)[2] == pytest.approx(-0.1 * 9.81, abs=0.1)
    before = _obj_in_tcp(world, box)
    for _ in range(20):
        world.step([0.01, 0, 0, 0, 0, 0, 1.0])
    world.step([0] * 6 + [1.0])
    assert world.tcp_pose()[0][0] == pytest.approx(0.55, abs=1e-3)
    assert np.linalg.norm(_obj_in_tcp(world, box) - before) < 0.5e-3


def test_turning_the_hand_does_not_load_a_held_object_sideways(world):
    """A free object turned with the hand feels no more shear than before the turn. Stale contact normals
    made this 0.3 rad turn read as 0.9 N of shear (6 N on the card task's 15 N grip, as much as a press)."""
    world.reset_scene()
    world.reset_robot((0.4, 0.0, 0.15), DOWN, opening=0.06)
    box = world.add_box((0.03, 0.001, 0.02), (0.4, 0, 0.5), mass=0.03)
    world.grasp(box, (0.0, 0.0, 0.01), (0, 0, 0, 1), force=10.0)
    world.step([0] * 6 + [1.0])
    before = world.pad_contacts()[:, 3:5].sum(0)
    for _ in range(10):
        world.step([0, 0, 0, 0, 0, 0.03, 1.0])
    world.step([0] * 6 + [1.0])
    after = world.pad_contacts()[:, 3:5].sum(0)
    assert np.linalg.norm(after - before) < 0.3


CORNERS = np.array([[-4.0, -2.0], [4.0, -2.0], [4.0, 2.0], [-4.0, 2.0]])  # mm, a pinched face's patch
GAP = 8.0  # mm between the pads


def _press(cop, shear=(0.0, 0.0), force=10.0):
    """Rows of `force` N on the patch's corners, centred at cop (mm), with `shear` N in all."""
    weights = force / 4 + force * (CORNERS[:, 0] * cop[0] / 64 + CORNERS[:, 1] * cop[1] / 16)
    return np.column_stack([CORNERS, weights, np.outer(weights / force, shear)])


def _cop(rows):
    return rows[:, :2].T @ rows[:, 2] / rows[:, 2].sum()


def test_resolve_pinch_drops_what_the_object_does_not_feel():
    plain = resolve_pinch(_press((0, 0)), _press((0, 0)), GAP)
    assert np.allclose(plain, _press((0, 0)))
    # both pads' forces moved together along the pad
    assert np.allclose(resolve_pinch(_press((2.4, 0.5)), _press((2.4, 0.5)), GAP), plain)
    # the pads sheared against each other by 2 N, with the tilt whose moment balances that shear couple
    opposed = resolve_pinch(_press((0, 0.8), (0, 2)), _press((0, -0.8), (0, -2)), GAP)
    assert np.allclose(opposed, plain)


def test_resolve_pinch_keeps_the_pairs_force_and_moment_shared_evenly():
    tilted = resolve_pinch(_press((2.4, 0)), _press((-2.4, 0)), GAP)  # the object tilted in the grasp
    assert np.allclose(_cop(tilted), [2.4, 0.0]) and tilted[:, 2].sum() == pytest.approx(10.0)
    assert np.allclose(_cop(resolve_pinch(_press((2.4, 0)), _press((0, 0)), GAP)), [1.2, 0.0])  # half each
    # 2 N of shear on the skin pad alone: each pad carries 1 N, and the moment that shear made at the skin
    # pad's face (2 N x 4 mm from the mid-plane) moves to the normal forces, 8 N mm / 20 N = 0.4 mm
    lopsided = resolve_pinch(_press((0, 0), (2, 0)), _press((0, 0)), GAP)
    assert np.allclose(lopsided[:, 3:5].sum(0), [1.0, 0.0]) and np.allclose(_cop(lopsided), [-0.4, 0.0])


def test_resolve_pinch_lifts_off_rather_than_pull_and_leaves_an_unpinched_pad_alone():
    # tilted as far as the forces go (each pad's on its far edge) and sheared against each other on top:
    # a linear pressure carrying that moment would pull on the skin pad's -x edge; it lifts off there instead
    edge = _press((4.0, 0), (-2, 0))
    lifted = resolve_pinch(edge, _press((-4.0, 0), (2, 0)), GAP)
    assert np.allclose(lifted[:, 2], [0.0, 5.0, 5.0, 0.0]) and np.allclose(lifted[:, 3:5], 0.0)
    assert resolve_pinch(edge, np.zeros((0, 5)), GAP) is edge


def test_resolve_pinch_reads_the_patch_whichever_of_its_vertices_bullet_kept():
    # the (-4, -2) corner's point replaced by an inner one, the forces re-solved to the same balance
    kept = np.array([[4.0, -2.0, 2.5, 0, 0], [4.0, 2.0, 1.25, 0, 0], [-4.0, 2.0, 1.25, 0, 0], [-2.0, 0.0, 5.0, 0, 0]])
    assert np.allclose(resolve_pinch(kept, _press((0, 0)), GAP), _press((0, 0)))


def test_a_held_stick_drags_both_pads_down_by_its_weight_whichever_body_bullet_holds_first():
    """The engine holds the usb task's pinch with the stick as its body A (test_grasp_holds_through_a_20cm_transport's
    box the other way round); a query filtered on the pad flips that pair's normals but not its friction, and
    read the weight as lift."""
    env = make_env("usb", sensors=("skin",), camera_hz=0)
    env.reset(seed=0)
    w = env.world
    points = p.getContactPoints(physicsClientId=w.client)
    assert any(c[2] == w.body and c[4] == w.pad_link for c in points)  # the swapped order this test is for
    friction = _friction_on_pads(w)
    mass = p.getDynamicsInfo(env.task.scene.held, -1, physicsClientId=w.client)[0]
    env.close()
    assert friction[2] == pytest.approx(-mass * 9.81, abs=0.05)


def test_a_pinched_box_reads_its_patch_centre_wherever_bullet_put_the_force(world):
    """The skin reads a pinched, untouched box at its patch's centre, as it would a compliant pad's."""
    world.reset_scene()
    world.reset_robot((0.4, 0.0, 0.15), DOWN, opening=0.06)
    box = world.add_box((0.012, 0.001, 0.005), (0.4, 0, 0.5), mass=0.02)
    world.grasp(box, (0.003, 0.0, 0.0), (0, 0, 0, 1), force=10.0)
    for _ in range(3):
        world.step([0] * 6 + [1.0])
        rows = world.pad_contacts()
        assert rows[:, 2].sum() == pytest.approx(10.0, abs=1.0)
        assert np.linalg.norm(_cop(rows) - rows[:, :2].mean(0)) < 0.3  # mm: the box's weight's moment is tiny


def test_pushed_peg_penetrates_less_than_0_3_mm(world):
    world.reset_scene()
    block = world.add_box((0.05, 0.05, 0.02), (CX, CY, 0.02))  # top face at z = 0.04
    peg = world.add_box((0.006, 0.006, 0.03), (CX, CY, 0.5), mass=0.05)
    world.reset_robot((CX, CY, 0.09), DOWN, opening=0.03)
    world.grasp(peg, (0, 0, -0.01), (0, 0, 0, 1), force=15.0)  # peg tip 20 mm below the TCP
    depth, force = [], []

    def track(w):
        pts = p.getContactPoints(bodyA=peg, bodyB=block, physicsClientId=w.client)
        depth.append(max((-c[8] for c in pts), default=0.0))
        force.append(sum(c[9] for c in pts))

    world.add_step_callback(track)
    for _ in range(20):  # 5 cm down against a surface 3 cm below: keeps pushing for ~1 s
        world.step([0, 0, -0.0025, 0, 0, 0, 1.0])
    pushing = np.array(force[-120:])  # the last 0.5 s
    assert pushing.min() > 5.0  # it really pushed, all along
    assert np.median(pushing) < 15.0  # the lead cap bounds a sustained push (~12 N + weight)
    assert max(depth) < 0.3e-3


def test_a_hand_held_back_sideways_still_presses_down_with_the_full_lead():
    actual = np.array([0.4, 0.0, 0.1])
    v = np.array([0.05, 0.0, -0.05])
    pos, v_out = _limit_lead_pos(actual + [0.01, 0.0, -0.01], actual, v)  # blocked both ways
    np.testing.assert_allclose(pos - actual, [LEAD_POS, 0.0, -LEAD_POS])  # each part at its own cap
    np.testing.assert_allclose(v_out, 0.0)  # at the cap, nothing pushes on toward a moving target
    pos, v_out = _limit_lead_pos(actual + [0.006, 0.008, -0.0005], actual, v)  # blocked sideways only
    np.testing.assert_allclose(pos - actual, [0.6 * LEAD_POS, 0.8 * LEAD_POS, -0.0005])  # sideways scaled
    np.testing.assert_allclose(v_out, [0.0, 0.0, -0.05])  # the free vertical part keeps its feedforward


def test_step_samples_every_stream_at_its_rate():
    w = Workcell(sensors=("skin",), camera_hz=30)
    box = w.add_box((0.01, 0.01, 0.02), (CX, CY, 0.5), mass=0.05)
    w.grasp(box, (0, 0, 0), (0, 0, 0, 1), force=8.0)
    t0 = w.time
    s = w.step([0] * 6 + [1.0])
    assert w.time == pytest.approx(t0 + 1 / CONTROL_HZ)
    assert all(s.images[c].shape == (3,) + IMAGE_SHAPE and s.images[c].dtype == np.uint8 for c in CAMERAS)
    assert len(s.pad_contacts) == SKIN_HZ // CONTROL_HZ and all(c.shape[1] == 5 for c in s.pad_contacts)
    assert all(abs(c[:, 2].sum() - 8.0) < 0.8 for c in s.pad_contacts)  # averaged, not summed, over steps
    assert np.allclose(s.pad_t, t0 + np.arange(1, 11) / SKIN_HZ)
    for rot in s.pad_rot:
        assert np.allclose(rot @ rot.T, np.eye(3), atol=1e-9)
        # The pad normal points from the left finger toward the object: -y of the TCP.
        tcp_y = quat_to_matrix(w.tcp_pose()[1])[:, 1]
        assert np.allclose(rot.T[:, 2], -tcp_y, atol=1e-3)
    w.close()


def test_cameras_see_the_robot_and_the_wrist_sees_the_fingers():
    w = Workcell(sensors=("skin",), camera_hz=10)
    w.reset_robot((CX, CY, 0.12), DOWN, opening=0.08)
    first = {c: w.render(c) for c in CAMERAS}
    for c in CAMERAS:
        assert first[c].shape == IMAGE_SHAPE and first[c].std() > 5
    w.reset_robot((CX - 0.1, CY + 0.1, 0.2), DOWN, opening=0.08)  # the robot moves: static views change
    for c in ("cam1", "cam2", "cam3"):
        assert np.abs(w.render(c).astype(int) - first[c]).mean() > 0.5
    wide = w.render("wrist")
    w.reset_robot((CX - 0.1, CY + 0.1, 0.2), DOWN, opening=0.01)  # the fingers close: the wrist view changes
    assert np.abs(w.render("wrist").astype(int) - wide).mean() > 2
    w.close()


class BoxTask(Task):
    """A box on the table; success once the TCP is below 7.5 cm."""

    name = "box"
    variations = ("far",)
    max_steps = 3

    def sample_config(self, rng):
        return {"x": float(rng.uniform(0.35, 0.55)), "y": float(rng.uniform(-0.1, 0.1))}

    def build(self, world, config, variation):
        self.box = world.add_box((0.02, 0.02, 0.02), (config["x"], config["y"], 0.02), colour=(0.2, 0.4, 0.9, 1))
        world.reset_robot((config["x"], config["y"], 0.10), DOWN, opening=0.05)

    def status(self, world):
        return bool(world.tcp_pose()[0][2] < 0.075), None


def test_env_reset_step_and_determinism():
    env = make_env(BoxTask(), sensors=(), seed=0, camera_hz=30)
    obs, info = env.reset(seed=7)
    assert set(obs) == set(CAMERAS) | {"proprio"}
    assert obs["cam1"].shape == (3,) + IMAGE_SHAPE and obs["proprio"].shape == (PROPRIO_DIM,)
    assert obs["proprio"].dtype == np.float32 and obs["proprio"][6] >= 0
    actions = [[0.003, -0.002, -0.01, 0, 0, 0.02, 0.5]] * 2
    run_a = [env.step(a)[0] for a in actions]
    obs2, info2 = env.reset(seed=7)
    assert info2["config"] == info["config"]
    assert all(np.array_equal(obs[k], obs2[k]) for k in obs)
    run_b = [env.step(a) for a in actions]
    for oa, (ob, *_rest) in zip(run_a, run_b):
        assert all(np.array_equal(oa[k], ob[k]) for k in oa)
    _, reward, terminated, truncated, step_info = env.step([0, 0, -0.01, 0, 0, 0, 0.5])
    assert terminated and reward == 1.0 and step_info["success"] and step_info["failure"] is None
    assert env.reset(seed=8)[1]["config"] != info["config"]
    env.close()


def test_env_rejects_bad_input_clearly():
    with pytest.raises(ValueError, match="unknown task"):
        make_env("no_such_task", sensors=())
    with pytest.raises(ValueError, match="unknown variation"):
        make_env(BoxTask(), sensors=(), variation="upside_down")
    with pytest.raises(ValueError, match="unknown sensor"):
        make_env(BoxTask(), sensors=("sonar",))
    with pytest.raises(ValueError, match="choose one"):
        Workcell(sensors=("skin", "digit"))


def test_views_picture_shows_each_variation_under_its_task(tmp_path, monkeypatch, capsys):
    import cv2

    from sim import cameras
    from sim.tasks import TASKS

    out = tmp_path / "views.png"
    monkeypatch.setattr("sys.argv", ["cameras", "--tasks", "usb", "--variations", "--out", str(out)])
    cameras.main()
    picture = cv2.imread(str(out))
    rows = 1 + len(TASKS["usb"].variations)
    assert picture.shape == (rows * 2 * IMAGE_SHAPE[0], len(CAMERAS) * 2 * IMAGE_SHAPE[1], 3)
    wrist = [row[:, -2 * IMAGE_SHAPE[1]:].astype(int) for row in np.split(picture, rows)]
    assert all(np.abs(w - wrist[0]).mean() > 1 for w in wrist[1:])  # each variation's held object looks different
    monkeypatch.setattr("sys.argv", ["cameras", "--tasks", "usb,peg"])
    with pytest.raises(SystemExit) as e:
        cameras.main()
    assert e.value.code == 2 and "unknown task 'peg'; allowed: plug, usb, card, book" in capsys.readouterr().err
