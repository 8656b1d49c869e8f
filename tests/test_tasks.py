"""Tasks without the arm: fixtures build at the grid corners, the checks accept real insertions and reject forced
ones, configurations are fixed/disjoint/serialisable, bad variations fail clearly. Real PyBullet throughout."""
import itertools
import json

import numpy as np
import pybullet as p
import pytest

from sim.tasks import TASKS
from sim.tasks.book import BOOK_DEPTH, BOOK_FRONT, RACK_FRONT, BookTask, target_spine_xy, tilt
from sim.tasks.geom import CHAMFER_SLOPE, MM, ROUND_END, ROUND_RADIUS, Box, chamfer_walls, compound_body, end_profile, \
    grown, rect_minus_holes, rot
from sim.tasks.plug import CLEARANCE
from sim.tasks.standin import FloatingGrip, physics, step
from sim.tasks.tolerance import CAREFUL, SEAM_DRAGS, card_trial, centred_config, force_in, insertion_start, \
    insertion_trial, seam_drag


HELD = ("plug", "usb", "card")


@pytest.fixture
def client():
    c, _ = physics()
    yield c
    p.disconnect(c)


class StandInWorld:
    """The Workcell API the tasks assume, played by the floating grip (no arm)."""

    def __init__(self, client):
        self.client, self.callbacks, self.grip, self.tcp = client, [], None, None

    def reset_robot(self, tcp_pos, tcp_quat, opening):
        assert 0.0 < opening < 0.09
        self.tcp = (tcp_pos, tcp_quat)

    def grasp(self, body, pos_in_tcp, quat_in_tcp, force):
        self.grip = FloatingGrip(self.client, body, (pos_in_tcp, quat_in_tcp), *self.tcp, force)

    def add_step_callback(self, fn):
        self.callbacks.append(fn)

    def tcp_pose(self):
        return self.grip.tcp_pose() if self.grip else self.tcp

    def step(self, n):
        for _ in range(n):
            p.stepSimulation(physicsClientId=self.client)
            for fn in self.callbacks:
                fn(self)


def corner_configs(task):
    for x, y, yaw in itertools.product(task.grid_x, task.grid_y, sorted(set(task.yaw_deg))):
        yield {"fixture": {"x": x, "y": y, "yaw_deg": yaw},
               "grasp": {"offset_x": 3 * MM, "offset_z": -3 * MM, "angle_deg": 1.0}}


def test_rect_minus_holes_covers_exactly():
    holes = [(1.0, 2.0, 1.0, 3.0), (3.0, 4.0, 1.0, 3.0), (1.5, 2.5, 4.0, 4.5)]
    rects = rect_minus_holes((0.0, 5.0, 0.0, 5.0), holes)
    area = sum((b - a) * (d - c) for a, b, c, d in rects)
    assert area == pytest.approx(25.0 - 2.0 - 2.0 - 0.5)
    pts = np.random.default_rng(0).uniform(0, 5, (2000, 2))
    for x, y in pts:  # every point is in exactly one rectangle or in exactly one hole
        n = sum(a < x < b and c < y < d for a, b, c, d in rects + holes)
        assert n == 1
    with pytest.raises(ValueError, match="not strictly inside"):
        rect_minus_holes((0.0, 1.0, 0.0, 1.0), [(0.5, 1.5, 0.2, 0.4)])


@pytest.mark.parametrize("name", HELD)
def test_builds_at_grid_corners_and_holds(name):
    """Through the Workcell API: at every grid corner the fixture sits where configured, the object hangs in
    the grip clear of the fixture, nothing counts as a success yet."""
    task = TASKS[name]()
    for cfg in corner_configs(task):
        client, _ = physics()
        world = StandInWorld(client)
        task.build(world, cfg, None)
        world.step(60)
        pos, quat = p.getBasePositionAndOrientation(task.scene.fixture, physicsClientId=client)
        assert pos == pytest.approx((cfg["fixture"]["x"], cfg["fixture"]["y"], 0.0), abs=1e-9)
        assert np.degrees(p.getEulerFromQuaternion(quat)[2]) == pytest.approx(cfg["fixture"]["yaw_deg"], abs=1e-6)
        assert not p.getContactPoints(task.scene.held, task.scene.fixture, physicsClientId=client)
        assert task.status(world) == (False, None)
        held = np.array(p.getBasePositionAndOrientation(task.scene.held, physicsClientId=client)[0])
        assert np.linalg.norm(held - np.asarray(world.tcp_pose()[0])) < 6 * MM  # the 3+3 mm grasp offset
        p.disconnect(client)


@pytest.mark.parametrize("variation", [None, "5-books", "11-books"])
def test_book_rack_stands_still(variation, client):
    task = BookTask()
    cfg = task.held_out_configs()[0]
    scene = task.spawn(client, cfg, variation)
    assert len(scene.books) == {None: 8, "5-books": 5, "11-books": 11}[variation] and 0 in scene.books
    start = {k: p.getBasePositionAndOrientation(b, physicsClientId=client)[0] for k, b in scene.books.items()}
    step(client, scene, 240)
    for k, b in scene.books.items():
        moved = np.subtract(p.getBasePositionAndOrientation(b, physicsClientId=client)[0], start[k])
        assert np.linalg.norm(moved) < 1 * MM and tilt(client, b) < 0.5
    assert scene.status() == (False, None)


@pytest.mark.parametrize("name", ["plug", "usb"])
def test_straight_push_needs_alignment(name):
    """Physics, not the check: aligned within the clearance a careful push inserts, 1 mm off it does not (the
    tips stay on the chamfer, above the foot of its slope)."""
    task = TASKS[name]()
    assert insertion_trial(task, (0.25 * MM, 0.0), **CAREFUL)["ok"]
    m = insertion_trial(task, (0.0, 1.0 * MM), **CAREFUL)
    assert not m["ok"] and m["depth"] < TASKS[name].lead_in * CHAMFER_SLOPE


def test_chamfer_walls_narrow_a_hole_from_its_grown_outline_to_its_own():
    hole = (1.0, 3.0, -2.0, 5.0)
    walls = chamfer_walls(hole, 0.5, 0.3, -4.0, 0.0, (1, 1, 1, 1))
    top = np.array([c for w in walls for c in w.top])
    x0, x1, y0, y1 = grown(hole, 0.5)
    rim, inner = top[top[:, 2] == 0.0], top[top[:, 2] == -0.3]
    assert len(rim) == len(inner) == 8
    assert set(map(tuple, rim[:, :2])) == {(x0, y0), (x1, y0), (x1, y1), (x0, y1)}
    assert set(map(tuple, inner[:, :2])) == {(1.0, -2.0), (3.0, -2.0), (3.0, 5.0), (1.0, 5.0)}
    for w in walls:
        b = np.array(w.bottom)
        assert np.all(b[:, 2] == -4.0) and np.array_equal(b[:, :2], np.array(w.top)[:, :2])
        area = 0.5 * sum(b[i, 0] * b[i - 3, 1] - b[i - 3, 0] * b[i, 1] for i in range(4))  # shoelace, i -> i+1
        assert area > 0, "counter-clockwise seen from above, as the mesh's faces assume"


@pytest.mark.parametrize("name", ["plug", "usb"])
def test_chamfer_holds_a_pressed_pin_on_its_slope(name):
    """Pressed 1.5 mm off across its hole, a blade (the usb shell) rests on the chamfer at the height its geometry
    gives there, not in the hole (the slope's push does not beat the grip); beyond the lead-in's reach it stays on
    the flat face."""
    task, chamfer = TASKS[name](), TASKS[name].lead_in
    m = insertion_trial(task, (1.5 * MM, 0.0), **CAREFUL)
    off = m["offset"][0]
    assert not m["ok"] and 0.5 * MM < off < 1.55 * MM
    # the pin's inner edge on the slope; the usb shell's x-ends are ground round, so it meets the slope at the top
    # of its end's curve, that much above its bottom
    end_rise = ROUND_END ** 2 / (2 * ROUND_RADIUS) if name == "usb" else 0.0
    on_slope = CHAMFER_SLOPE * (chamfer - (off - CLEARANCE)) + end_rise
    assert abs(m["depth"] - on_slope) < 0.1 * MM, (m["depth"] / MM, on_slope / MM)
    reach = chamfer + CLEARANCE
    m = insertion_trial(task, (reach + 0.5 * MM, 0.0), **CAREFUL)
    face = 0.1 * MM if name == "usb" else 0.05 * MM  # the usb shell's round end, resting by the rim, dips 0.05 mm
    assert abs(m["depth"]) < face and abs(m["offset"][0] - reach - 0.5 * MM) < 0.05 * MM


@pytest.mark.parametrize("name", ["plug", "usb"])
def test_pins_slide_across_the_fixture_plate_seams(name):
    """Pressed on the face and dragged, the pins cross the seams between the plate's boxes (square ones stopped
    on them: the plug at y = +-3.675 mm, the usb shell at x = +-6.5 mm)."""
    for a, b in SEAM_DRAGS[name][:2]:
        m = seam_drag(TASKS[name](), np.array(a) * MM, np.array(b) * MM)
        assert m["crossed"], f"{a} -> {b} stopped at {m['reached'] / MM} mm"
        assert m["max_pen"] < 0.1 * MM


@pytest.mark.parametrize("axis", [0, 1])
def test_rounded_end_has_its_designed_shape(client, axis):
    """A box rounded along x or y: flat in the middle, rising at its ends as designed, in contact too (thin margin)."""
    half = [1 * MM, 1 * MM, 4 * MM]
    half[axis] = 3 * MM
    rounded = {("round_x", "round_y")[axis]: 1.5 * MM}
    body = compound_body(client, [Box(tuple(half), **rounded)], (0.0, 0.0, 0.1), mass=0.01)
    rise = dict(end_profile(half[axis], 1.5 * MM)[1:-1])  # u -> height above the bottom
    gap = 0.5 * MM
    for edge in np.array([0.0, 2.0, 2.6, 2.95]) * MM:  # a face from u = edge on, gap below the bottom
        centre = np.array([0.0, 0.0, 0.1 - half[2] - gap - 0.01])
        centre[axis] = edge + 0.01
        floor = compound_body(client, [Box((0.01, 0.01, 0.01))], tuple(centre), sharp=True)
        d = min(c[8] for c in p.getClosestPoints(body, floor, 0.01, physicsClientId=client))
        expected = gap + np.interp(edge, list(rise), list(rise.values()))
        assert abs(d - expected) < 0.03 * MM, (edge, d / MM, expected / MM)
        p.removeBody(floor, physicsClientId=client)
    with pytest.raises(ValueError, match="round_x/round_y"):
        end_profile(half[axis], 3.5 * MM)
    with pytest.raises(ValueError, match="not both"):
        compound_body(client, [Box(tuple(half), round_x=0.5 * MM, round_y=0.5 * MM)], (0.0, 0.0, 0.2))


@pytest.mark.parametrize("name,variation", [("plug", None), ("plug", "ground-pin"), ("usb", None),
                                            ("usb", "stick2")])
def test_forced_insertion_rejected_true_one_accepted(name, variation):
    task = TASKS[name]()
    cfg = centred_config(task)
    for error, accepted in (((0.0, 0.0), True), ((1.5 * MM, 0.0), False), ((0.0, 1.2 * MM), False)):
        client, _ = physics()
        scene = task.spawn(client, cfg, variation)
        grip = force_in(scene, client, error)  # at full depth; off-centre ones sit inside the walls
        assert scene.measure()["depth"] >= scene.depth  # a depth-only check would say: inserted
        ok, why = scene.status(grip.tcp_pose()[0])
        assert ok == accepted and (accepted or why.startswith("forced")), (error, why)
        p.disconnect(client)


@pytest.mark.parametrize("name", ["plug", "usb"])
def test_measure_says_whether_the_held_object_touches_the_fixture(name):
    task = TASKS[name]()
    cfg = centred_config(task)
    client, _ = physics()
    scene, _ = insertion_start(task, client, cfg, None, (0.0, 0.0))  # the pins just above their holes
    step(client, scene, 5)
    assert not scene.measure()["touch"]
    p.disconnect(client)
    client, _ = physics()
    scene = task.spawn(client, cfg, None)
    force_in(scene, client, (1.5 * MM, 0.0))  # pressed into the walls
    assert scene.measure()["touch"]
    p.disconnect(client)


@pytest.mark.parametrize("name", ["plug", "usb"])
def test_measure_gives_the_pins_offset_from_their_holes_in_the_fixture_plane(name):
    task = TASKS[name]()
    cfg = centred_config(task)
    cfg["fixture"]["yaw_deg"] = 30.0  # the offset is the fixture's x, y, not the world's
    client, _ = physics()
    scene = task.spawn(client, cfg, None)
    force_in(scene, client, (0.0, 0.0), seconds=0.0)  # lined up over the holes, at depth, not stepped
    lined_up = p.getBasePositionAndOrientation(scene.held, physicsClientId=client)
    fquat = p.getBasePositionAndOrientation(scene.fixture, physicsClientId=client)[1]
    error = np.array([1.5, -0.7]) * MM
    shifted = np.asarray(lined_up[0]) + rot(fquat) @ np.r_[error, 0.0]
    p.resetBasePositionAndOrientation(scene.held, shifted, lined_up[1], physicsClientId=client)
    np.testing.assert_allclose(scene.measure()["offset"], error, atol=1e-6)
    p.disconnect(client)


def test_card_swipe_check():
    assert card_trial(0.5 * MM, 0.0, **CAREFUL)["ok"]
    missed = card_trial(8.0 * MM, 0.0, 80.0, None)  # pressed hard on the wall top beyond the slope, swiped along it
    assert not missed["ok"] and not missed["entered"]


def test_card_forced_into_wall_rejected(client):
    task = TASKS["card"]()
    scene = task.spawn(client, centred_config(task), None)
    reader = p.getBasePositionAndOrientation(scene.fixture, physicsClientId=client)[0]
    pos = np.add(reader, (2.0 * MM, 0.0, 0.025 + 39 * MM))  # bottom 15 mm deep, 2 mm into the wall
    p.resetBasePositionAndOrientation(scene.held, pos, (0, 0, 0.7071068, 0.7071068), physicsClientId=client)
    step(client, scene, 5)
    assert scene.status() [0] is False and scene.status()[1].startswith("forced")


def test_book_checks(client):
    task = BookTask()
    scene = task.spawn(client, task.held_out_configs()[0], None)
    book = scene.books[0]
    # held in the air in front of the rack: success
    out = (RACK_FRONT - 0.12, 0.0, 0.15)
    p.resetBasePositionAndOrientation(book, out, (0, 0, 0, 1), physicsClientId=client)
    cid = p.createConstraint(book, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0], out, physicsClientId=client)
    step(client, scene, 24)
    assert scene.status(out) == (True, None)
    assert scene.status((0.9, 0.0, 0.5))[0] is False  # nothing holds it near the TCP
    # let go: it falls on the table
    p.removeConstraint(cid, physicsClientId=client)
    step(client, scene, 240)
    assert scene.status()[1] in ("dropped", "toppled: the target book fell over")
    # a neighbour knocked over
    other = scene.books[1]
    p.resetBasePositionAndOrientation(other, (RACK_FRONT - 0.1, 0.2, 0.02),
                                      p.getQuaternionFromEuler((np.pi / 2, 0, 0)), physicsClientId=client)
    step(client, scene, 2)
    assert scene.status() == (False, "toppled: another book fell over")


def test_book_progress_reports_tilt_and_how_far_the_book_is_out(client):
    task = BookTask()
    scene = task.spawn(client, task.held_out_configs()[0], None)
    standing = scene.progress()
    assert standing["tilt_deg"] < 1.0
    assert standing["out_mm"] == pytest.approx(-(BOOK_FRONT - RACK_FRONT + BOOK_DEPTH) / MM, abs=1.0)  # in the rack
    book = scene.books[scene.target]
    pos = p.getBasePositionAndOrientation(book, physicsClientId=client)[0]
    p.resetBasePositionAndOrientation(book, pos, p.getQuaternionFromEuler((0, -np.radians(30), 0)),
                                      physicsClientId=client)
    assert scene.progress()["tilt_deg"] == pytest.approx(30.0, abs=0.01)
    p.resetBasePositionAndOrientation(book, (RACK_FRONT - 0.12, 0.0, 0.15), (0, 0, 0, 1), physicsClientId=client)
    assert scene.progress()["out_mm"] == pytest.approx((0.12 - BOOK_DEPTH / 2) / MM, abs=1.0)  # centre 120 mm out
    assert scene.progress()["other_out_mm"] < 0 and scene.progress()["other_tilt_deg"] < 1.0  # the others stand


def test_the_red_book_stands_where_its_configuration_says(client):
    task = BookTask()
    for config in task.held_out_configs()[:3]:
        scene = task.spawn(client, config, None)
        pos = p.getBasePositionAndOrientation(scene.books[scene.target], physicsClientId=client)[0]
        assert (pos[0] - BOOK_DEPTH / 2, pos[1]) == pytest.approx(target_spine_xy(config), abs=1e-9)
        p.resetSimulation(physicsClientId=client)


def test_book_progress_tells_a_neighbour_pulled_out_instead(client):
    task = BookTask()
    scene = task.spawn(client, task.held_out_configs()[0], None)
    wrong = scene.books[next(k for k in scene.books if k != scene.target)]
    pos = p.getBasePositionAndOrientation(wrong, physicsClientId=client)[0]
    p.resetBasePositionAndOrientation(wrong, pos, p.getQuaternionFromEuler((0, -np.radians(20), 0)),
                                      physicsClientId=client)
    assert scene.progress()["other_tilt_deg"] == pytest.approx(20.0, abs=0.01)
    p.resetBasePositionAndOrientation(wrong, (RACK_FRONT - 0.12, 0.3, 0.15), (0, 0, 0, 1), physicsClientId=client)
    moved = scene.progress()
    assert moved["other_out_mm"] == pytest.approx((0.12 - BOOK_DEPTH / 2) / MM, abs=1.0)
    assert moved["tilt_deg"] < 1.0 and moved["out_mm"] < 0  # the red book still stands in the rack


@pytest.mark.parametrize("name", TASKS)
def test_configs_fixed_disjoint_serialisable(name):
    a, b = TASKS[name](), TASKS[name]()
    held = a.held_out_configs()
    assert len(held) == 10 and held == b.held_out_configs()
    assert json.loads(json.dumps(held)) == held
    rng = np.random.default_rng(1)
    sampled = [a.sample_config(rng) for _ in range(300)]
    assert json.loads(json.dumps(sampled)) == sampled
    assert sampled[:5] == [b.sample_config(r) for r in [np.random.default_rng(1)] for _ in range(5)]
    if name == "book":
        orders = {tuple(c["order"]) for c in held}
        assert len(orders) == 10 and not orders & {tuple(c["order"]) for c in sampled}
        assert all(sorted(c["order"]) == list(range(8)) for c in sampled)
        return
    for c in sampled:
        f = c["fixture"]
        assert a.grid_x[0] <= f["x"] <= a.grid_x[1] and a.grid_y[0] <= f["y"] <= a.grid_y[1]
        assert a.yaw_deg[0] <= f["yaw_deg"] <= a.yaw_deg[1]
        assert abs(c["grasp"]["offset_x"]) <= a.grasp_offset and abs(c["grasp"]["angle_deg"]) <= a.grasp_angle
        assert not any(a._near(c, h) for h in held)
    for h in held:
        assert a.grid_x[0] <= h["fixture"]["x"] <= a.grid_x[1] and a.grid_y[0] <= h["fixture"]["y"] <= a.grid_y[1]


@pytest.mark.parametrize("name", TASKS)
def test_unknown_variation_names_the_allowed(name, client):
    task = TASKS[name]()
    cfg = task.held_out_configs()[0]
    with pytest.raises(ValueError) as err:
        task.spawn(client, cfg, "purple")
    assert all(v in str(err.value) for v in task.variations) and "purple" in str(err.value)
    with pytest.raises(ValueError):
        task.build(StandInWorld(client), cfg, "purple")


@pytest.mark.parametrize("name", HELD)
def test_every_variation_builds(name):
    task = TASKS[name]()
    for v in (None,) + task.variations:
        client, _ = physics()
        world = StandInWorld(client)
        task.build(world, task.held_out_configs()[3], v)
        world.step(30)
        assert task.status(world) == (False, None), v
        p.disconnect(client)


def test_book_hand_force_counts_what_presses_the_red_book_not_its_neighbours_squeeze():
    # one engine step per physics step, as the workcell steps them: with numSubSteps the engine reports
    # the last substep's share of a contact force
    client, _ = physics(substeps=1)
    task = BookTask()
    scene = task.spawn(client, task.held_out_configs()[0], None)
    step(client, scene, 60)  # the bookend's squeeze settles: the neighbours press the red book sideways
    assert scene.hand_force() == pytest.approx(0.0, abs=1e-6)
    book = scene.books[scene.target]
    top = p.getAABB(book, physicsClientId=client)[1][2]
    y = p.getBasePositionAndOrientation(book, physicsClientId=client)[0][1]
    weight = p.createMultiBody(1.0, p.createCollisionShape(p.GEOM_BOX, halfExtents=(0.01, 0.005, 0.005),
                                                           physicsClientId=client),
                               basePosition=(BOOK_FRONT + 0.03, y, top + 0.006), physicsClientId=client)
    step(client, scene, 120)  # a 1 kg block comes to rest on its top
    assert scene.hand_force() == pytest.approx(9.81, rel=0.1)
    p.disconnect(client)
