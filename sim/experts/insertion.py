"""The insertion expert for plug and usb: approach, touch, feel around the face, push in when it drops.

A careful teleoperator with a plug in hand: they see the socket only to a few millimetres and do not know
exactly where the plug sits in the fingers, so they bring it over their best guess, lower it slowly until
they feel it land on the socket face, then slide it around while pressing lightly (plug: straight slides
back and forth across a disc, see Sweep; usb: a widening spiral); when it drops into the slots
they push it home. A drop that does not go on (a blade caught on an edge) makes them feel around the spot
(plug: first slide along the slots, where a caught blade end already is in x) or lift a little, and carry on.

What it may know (sim/experts/common.py): the socket pose with a person's perception error, drawn once per
episode; its own commanded hand pose; the pad's contact forces (with touch=True only). The spiral and the
press force are what REFERENCE section 4 measured to work with a force-limited grip.
touch=False: the same estimate, no feedback: it lowers the plug onto its guess and pushes.
"""
from __future__ import annotations

from collections import deque

import numpy as np
import pybullet as p

from schema import CONTROL_HZ
from sim.experts.common import Expert, commanded_pose, perturb_direction, step_toward
from sim.tasks.geom import MM, box_corners, grasp_pose_in_tcp, pose, rect_centres, yaw_quat
from sim.world import STIFFNESS_POS, matrix_to_rotvec, quat_to_matrix

ABOVE = 8 * MM  # the descent starts this far above the estimated contact height
TOUCH_SHEAR = 2.0  # N: a pad-shear change this big (vs the reset baseline) is a touch
TOUCH_LAG = 1.0 * MM  # or the hand held back this far behind a downward command
# How to feel around, per task: N pressed, m/s along the path, N to push home; whether a catch on the face
# (held back off the path) means lift; the most N the hand may be held back sideways before that counts as
# a catch; how far below the face a dip starts the insertion, the face being the first touch (ride 0) or the
# median of the last `ride` heights the hand slid at.
# A usb shell's 12 mm wide tip tilts into a port it half covers: dragged on at the plug's 8 N and 2 cm/s, or
# pushed home at 12 N while tilted, it is forced into the port's rim (> 0.5 mm deep); a catch is a rim edge
# hooking the sunk shell, so usb lifts clear of it (45/50 vs 43/50 with 5 N and pushing). Dragged on at a rim
# edge it went past 0.5 mm within two or three steps at 3-8 N sideways, and passed over ports with a 0.1 mm
# dip that a first touch 0.1 mm low hid: the drag limit and the riding height took usb from 45/50 to 48/50
# (seeds 0-49; 41/50 to 46/50 on seeds 1000-1049) and from 8/10 to 10/10 held-out.
# path: how to cover the face around the first touch, "spiral" or "sweep" (see Sweep; usb keeps the spiral its
# drag limit and riding height were tuned on).
# groove: after a catch, first slide this far each way along the slots' long axis (the fixture's y as seen;
# 0: not at all). A plug blade slid across its slot catches on the slot's far wall wherever its end overlaps
# the slot in y, up to 7 mm from lined up (a person feels the pin drop into the groove): then x is about right
# and y is off, which the small spiral (LOCAL_RADIUS) does not reach (a trial search in lanes along x, plug
# seed 0: seven catches 2-4 mm off in y before a lane passed over the slots). With it, plug seeds 0-24 need a
# median 63 steps (85 without), all inserted.
SEARCH = {"plug": dict(force=8.0, speed=0.02, push=12.0, lift_on_catch=False, drag=np.inf, dip=0.15 * MM, ride=0,
                       path="sweep", groove=7 * MM),
          "usb": dict(force=3.0, speed=0.01, push=6.0, lift_on_catch=True, drag=3.5, dip=0.06 * MM, ride=5,
                      path="spiral", groove=0.0)}
PITCH_PER_CLEARANCE = 1.4  # spiral pitch / clearance per side (1.8 let the noisy path miss holes)
SEARCH_RADIUS = 10 * MM
SWEEP_RADIUS = 8 * MM  # a sweep's disc: over two sigma of where the pins land (perception 2.5 mm, grip +-3 mm along x)
SWEEP_TURN = np.radians(60)  # at the edge, head back in within this angle of the centre
ON_TRACK = 1.0 * MM  # the path's point only advances while the hand is this close to it
CAUGHT_STEPS = 3  # this many steps held off the path: a pin edge may have caught on a hole's rim
BACK_OFF = 0.3 * MM  # pushing in after a catch, first step back this far from the wall it hooked on
# A catch that did not go in: feel around the spot (a small spiral) out to this radius before going on (a
# blade end on a slot's rim is a millimetre or two from the slot). Added when the strip plate's box seams
# still caught square blade ends (9-15 catches in a long search; fixed by rounding them, sim/tasks/geom.py):
# after a push alone a plug lifted and skipped on, and on held-out configuration 2 the spiral reached only
# 8.9 mm in 450 steps.
LOCAL_RADIUS = 1.5 * MM
DROP = 1.5 * MM  # the hand this far below the touch height: the pins are going in
ON_FACE = 0.2 * MM  # a height this close to the first touch is the face slid on (not a lift, not a dip)
STALL_STEPS = 5  # control steps pushing without going deeper: a false drop
# A dip this close to where a push just stalled is that same false dip: the feel-around starts on it, so
# counting it again ended the local spiral at its first step (usb: a shell end tilted into the port from
# 1-3 mm along x was pushed, lifted and skipped over, again and again, until the episode timed out).
SAME_SPOT = 0.5 * MM
LIFT = 1 * MM  # lift this far off a false drop before searching on
SKIP = 1.5 * MM  # and carry on this far along the path, past the false spot
ROT_STEP = np.radians(2.0)  # rad per control step when turning to the estimated yaw


def clearance_of(scene) -> float:
    """Smallest gap per side between a pin and its hole (m): the geometry a person knows by eye."""
    gaps = []
    for pin, (x0, x1, y0, y1) in zip(scene.pins, scene.holes):
        gaps += [(x1 - x0) / 2 - pin.half[0], (y1 - y0) / 2 - pin.half[1]]
    return float(min(gaps))


def spiral_point(theta: float, pitch: float) -> np.ndarray:
    """Archimedean spiral r = pitch * theta / 2 pi: consecutive turns are `pitch` apart."""
    r = pitch * theta / (2 * np.pi)
    return np.array([r * np.cos(theta), r * np.sin(theta)])


class InsertionExpert(Expert):
    # --- episode start: the one look at the scene -----------------------------------------------
    def reset(self, obs, info) -> None:
        prm, scene = self.params, self.env.task.scene
        self.rng = np.random.default_rng(self.seed)
        fix_pos, fix_quat = pose(self.world.client, scene.fixture)
        fix_yaw = p.getEulerFromQuaternion(fix_quat)[2]
        est_pos = np.asarray(fix_pos) + self.rng.normal(0, prm.perception_mm * MM, 3)
        est_yaw = fix_yaw + np.radians(self.rng.normal(0, prm.perception_yaw_deg))
        self.axis = unit(est_yaw)  # the fixture's x axis as seen: a sweep's first slide goes along it

        # The hand's goal orientation: fingers down, turned by the estimated fixture yaw.
        _, start_quat = self.env.task.start_pose()
        self.goal_rot = quat_to_matrix(p.multiplyTransforms((0, 0, 0), yaw_quat(est_yaw), (0, 0, 0),
                                                            start_quat)[1])
        # Where the TCP must be for the pins' tip centroid (nominal grasp) to sit on the holes' centroid.
        tips = np.concatenate([box_corners(b) for b in scene.pins])
        tip_obj = np.array([tips[:, 0].mean(), tips[:, 1].mean(), tips[:, 2].min()])
        g_pos, g_quat = grasp_pose_in_tcp(0.0, 0.0, 0.0)
        tip_tcp = np.asarray(g_pos) + quat_to_matrix(g_quat) @ tip_obj
        holes = rect_centres(scene.holes).mean(0)
        hole_world = est_pos + quat_to_matrix(yaw_quat(est_yaw)) @ np.array([holes[0], holes[1], scene.top])
        self.goal = hole_world - self.goal_rot @ tip_tcp  # TCP position with the tips just on the face

        self.pitch = PITCH_PER_CLEARANCE * clearance_of(scene)
        style = SEARCH[self.env.task.name]
        self.search_force, self.search_speed, self.push_force = style["force"], style["speed"], style["push"]
        self.lift_on_catch, self.sweep = style["lift_on_catch"], style["path"] == "sweep"
        self.drag_lead, self.dip, self.ride = style["drag"] / STIFFNESS_POS, style["dip"], style["ride"]
        self.groove = style["groove"] * np.array([-self.axis[1], self.axis[0]])  # along the slots, as seen
        self.baseline = self._shear()
        self.phase = "approach"
        self.touch_z = None
        self.best_z = None
        self.stall = 0
        self.stalled_at = np.full(2, np.inf)
        self.lift_to = None

    # --- feedback --------------------------------------------------------------------------------
    def _shear(self) -> np.ndarray:
        rows = self.world.pad_contacts()
        return rows[:, 3:5].sum(0) if len(rows) else np.zeros(2)

    def _touching(self, tcp: np.ndarray, target: np.ndarray, lag_counts: bool = True) -> bool:
        """A pad-shear change, or (at contact speed only) the hand held back behind a downward command.

        At approach speed the free arm lags its target by more than TOUCH_LAG, so there shear alone counts.
        """
        if not self.touch:
            return False
        shear = np.linalg.norm(self._shear() - self.baseline) > TOUCH_SHEAR
        return shear or (lag_counts and (tcp[2] - target[2]) > TOUCH_LAG)

    # --- one 10 Hz decision ------------------------------------------------------------------------
    def act(self, obs) -> np.ndarray:
        prm = self.params
        tcp = self.world.tcp_pose()[0]
        target, target_rot = commanded_pose(self.world)
        press = None  # N to press down with, where in contact
        if self.phase == "approach":
            waypoint, speed = self.goal + [0, 0, ABOVE], prm.approach_speed
            if np.linalg.norm(tcp - waypoint) < 1 * MM:
                self.phase = "descend"
            if tcp[2] > self.goal[2] + 2 * ABOVE:
                # Far above anything: the grip settles as the arm starts moving (pad shear shifts by up to
                # ~6 N), so the operator's sense of "free" is re-zeroed here rather than kept from the reset.
                self.baseline = self._shear()
            elif self._touching(tcp, target, lag_counts=False):  # a big error in height: touched on the way
                self._start_search(tcp)
        if self.phase == "descend":
            waypoint, speed = np.array([*self.goal[:2], tcp[2] - 0.01]), prm.contact_speed
            if self._touching(tcp, target):
                self._start_search(tcp)
            elif not self.touch and tcp[2] < self.goal[2] + 1 * MM:
                self.phase = "push"  # no feel: lower onto the guess and push
        if self.phase == "search":
            waypoint, speed, press = self._search_step(tcp, target)
        if self.phase == "lift":
            waypoint, speed = np.array([*tcp[:2], self.lift_to]), prm.contact_speed
            if tcp[2] >= self.lift_to - 0.3 * MM:
                self.phase, self.caught = "search", 0
        if self.phase == "insert":
            waypoint, speed, press = self._insert_step(tcp)
        if self.phase == "push":
            waypoint, speed, press = np.array([*self.goal[:2], tcp[2]]), prm.contact_speed, self.push_force

        delta = step_toward(target, waypoint, speed)
        if press is not None:  # force by lag: the impedance arm presses with stiffness x lead
            delta[2] = (tcp[2] - press / STIFFNESS_POS) - target[2]

        delta = perturb_direction(delta, self.rng, prm.perturb_deg)
        turn = matrix_to_rotvec(self.goal_rot @ target_rot.T)
        angle = np.linalg.norm(turn)
        if angle > ROT_STEP:
            turn *= ROT_STEP / angle
        return np.concatenate([delta, turn, [1.0]])

    def _start_search(self, tcp) -> None:
        self.phase = "search"
        self.touch_z = tcp[2]
        self.path = self._main_path(tcp[:2].copy())
        self.main = None  # the main path, kept while feeling around a catch
        self.feel = []  # the feel-around's paths still to go
        self.caught = 0
        self.face = deque(maxlen=self.ride)  # the last `ride` heights slid at on the face

    def _main_path(self, centre: np.ndarray):
        if self.sweep:
            return Sweep(centre, SWEEP_RADIUS, self.axis, self.rng)
        return Spiral(centre, SEARCH_RADIUS, self.pitch)

    def _search_step(self, tcp, target):
        """Slide along the path, pressing lightly; a drop starts the insertion, a catch a push (usb: a lift)."""
        if tcp[2] < self.touch_z - DROP:
            self._start_insert(tcp, 0.0, hooked=False)
            return self._insert_step(tcp)
        point = self.path.point()
        if np.linalg.norm(tcp[:2] - point) < ON_TRACK:
            self.caught = 0
            if not self.path.advance(self.search_speed / CONTROL_HZ):  # this path is used up
                if self.feel:  # feeling around a catch: its next path
                    self.path = self.feel.pop(0)
                else:
                    if self.main:  # the feel-around a catch is done: back to the main path
                        self.main.resume(tcp[:2])
                    self.path, self.main = self.main or self._main_path(self.path.centre), None
            point = self.path.point()
        else:
            self.caught += 1
        if np.linalg.norm((target - tcp)[:2]) > self.drag_lead:
            self.caught = CAUGHT_STEPS
        face = np.median(self.face) if self.face else self.touch_z
        low = tcp[2] < face - self.dip  # a pin tip partly in a hole
        if abs(tcp[2] - self.touch_z) < ON_FACE and not low:
            self.face.append(tcp[2])
        dipped = low and np.linalg.norm(tcp[:2] - self.stalled_at) > SAME_SPOT  # not the one a push gave up on
        if self.caught >= CAUGHT_STEPS and not dipped and self.lift_on_catch:
            self._lift_and_skip(tcp)
            return np.array([*tcp[:2], self.lift_to]), self.params.contact_speed, None
        if self.caught >= CAUGHT_STEPS or dipped:
            # Dipped and held back: a pin tip hooked on the far wall of its hole, so ease back off that wall
            # and push. Dipped: stop dragging sideways (a pin scraping a wall as it drops in digs into it)
            # and push. Held back on the face (a blade's end on a hole's rim, see LOCAL_RADIUS): a push, then
            # feel around the spot too.
            away = (point - tcp[:2]) / max(np.linalg.norm(point - tcp[:2]), 1e-9)
            back = BACK_OFF * away if dipped and self.caught >= CAUGHT_STEPS else 0.0
            self._start_insert(tcp, -back, hooked=True)
            return self._insert_step(tcp)
        return np.array([*point, tcp[2]]), self.search_speed, self.search_force

    def _start_insert(self, tcp, nudge, hooked: bool) -> None:
        self.phase, self.stall, self.best_z, self.hooked = "insert", 0, tcp[2], hooked
        self.nudge = np.zeros(2) + nudge  # a sideways step that fades out: then the hole's walls guide the pins

    def _insert_step(self, tcp):
        """Push straight down; going no deeper for a while means a false drop or a catch that did not go in."""
        if tcp[2] < self.best_z - 0.2 * MM:
            self.best_z, self.stall = tcp[2], 0
        else:
            self.stall += 1
        if self.stall > STALL_STEPS:
            self.caught, self.stalled_at = 0, tcp[:2].copy()
            if self.hooked and self.main is None:  # a catch: a hole may be a millimetre or two away
                self.phase, self.main, spot = "search", self.path, tcp[:2].copy()
                slides = [Slides([spot + self.groove, spot - self.groove], start=spot)] if self.groove.any() else []
                self.path, *self.feel = slides + [Spiral(spot, LOCAL_RADIUS, self.pitch)]
            else:
                self._lift_and_skip(tcp)
        xy, self.nudge = tcp[:2] + self.nudge, self.nudge / 2
        return np.array([*xy, tcp[2]]), self.params.contact_speed, self.push_force

    def _lift_and_skip(self, tcp) -> None:
        """Lift clear of the face and search on SKIP further along the path, past the spot that held the pins."""
        self.phase, self.lift_to = "lift", self.touch_z + LIFT
        self.path.skip(SKIP, tcp[:2])


class Spiral:
    """An Archimedean spiral r = pitch * theta / 2 pi around `centre`, walked out to `radius`."""

    def __init__(self, centre: np.ndarray, radius: float, pitch: float):
        self.centre, self.radius, self.pitch, self.theta = centre, radius, pitch, 0.0

    def point(self) -> np.ndarray:
        return self.centre + spiral_point(self.theta, self.pitch)

    def advance(self, distance: float) -> bool:
        """Walk `distance` further along; False once past the radius."""
        r = self.pitch * self.theta / (2 * np.pi)
        self.theta += distance / max(r, self.pitch)
        return r <= self.radius

    def skip(self, distance: float, hand: np.ndarray) -> None:
        self.theta += distance / max(np.linalg.norm(hand - self.centre), self.pitch)

    def resume(self, hand: np.ndarray) -> None:
        """After feeling around a catch: carry on from where the spiral was."""


class Sweep:
    """Straight slides across a disc around `centre`, the first along `heading`; at the edge, turn back in.

    The search a policy can imitate from one observation: a spiral's next direction depends on how far along
    it the hand already is, which one observation does not show, so a policy learns the average of its moves,
    a wobble in place. A slide's next direction is the one it is going in, which the skin feels (the face's
    friction shears the pad against the motion) and a single camera frame does not. What starts and turns
    the slides is what a policy can see too: the first goes along the fixture's x axis (from a random
    heading a policy learns the demos' mean first move, zero, and never starts the slide whose shear would
    tell it where to go on), and they turn at a fixed distance from where the hand first touched, near the
    holes as seen (a disc that widened with the distance slid turned where no observation shows).
    """

    def __init__(self, centre: np.ndarray, radius: float, heading: np.ndarray, rng: np.random.Generator):
        self.centre, self.radius, self.rng = centre, radius, rng
        self.pos, self.heading = centre.copy(), np.asarray(heading, float)

    def point(self) -> np.ndarray:
        return self.pos

    def advance(self, distance: float) -> bool:
        """Slide `distance` on; past the edge and going outwards, turn back in. Never used up."""
        self.pos = self.pos + self.heading * distance
        out = self.pos - self.centre
        if np.linalg.norm(out) > self.radius and out @ self.heading > 0:
            self._turn_back(out)
        return True

    def _turn_back(self, out: np.ndarray) -> None:
        self.heading = unit(np.arctan2(-out[1], -out[0]) + self.rng.uniform(-SWEEP_TURN, SWEEP_TURN))

    def skip(self, distance: float, hand: np.ndarray) -> None:
        self.pos = hand + self.heading * distance

    def resume(self, hand: np.ndarray) -> None:
        """After feeling around a catch: slide off the way a turn at the edge would (straight on meets the same
        catch again: plug seed 1 went back to one slot rim four times)."""
        self._turn_back(hand - self.centre)
        self.pos = hand.copy()


class Slides:
    """Straight slides from `start` through `corners` in turn; used up at the last."""

    def __init__(self, corners: list, start: np.ndarray):
        self.centre, self.pos, self.corners = start, start, list(corners)

    def point(self) -> np.ndarray:
        return self.pos

    def advance(self, distance: float) -> bool:
        while self.corners:
            to = self.corners[0] - self.pos
            length = np.linalg.norm(to)
            if length > distance:
                self.pos = self.pos + to * distance / length
                return True
            distance -= length
            self.pos = self.corners.pop(0)
        return False

    def skip(self, distance: float, hand: np.ndarray) -> None:
        self.advance(distance)

    def resume(self, hand: np.ndarray) -> None:
        """A feel-around path is not resumed."""


def unit(angle: float) -> np.ndarray:
    return np.array([np.cos(angle), np.sin(angle)])
