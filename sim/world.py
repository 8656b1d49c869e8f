"""The workcell every task runs in: table, xArm 7 + gripper, fingertips, cameras, one clock.

One simulation clock drives everything. A control step (10 Hz) is 24 physics steps (240 Hz,
each split into SUBSTEPS solver substeps); the left pad's contacts are read after every
physics step and averaged over each 10 ms skin interval; cameras render at camera_hz.

The arm is a Cartesian impedance controller (joint torques = J^T (K e - D de) + gravity and
Coriolis from the model + a weak pull toward the rest pose in the null space). Its target
moves toward the commanded pose at a capped speed and never leads the actual TCP by more than
LEAD_POS sideways, LEAD_POS vertically and LEAD_ROT in rotation, so the force it can press with is
bounded by STIFFNESS_POS x LEAD_POS (~12 N) along the table and, separately, into it however long
a policy pushes: contact forces stay at the level of a slow teleoperator. The two position caps are
separate so that a hand held back sideways still presses down (and one held down still slides), as
a person pushing a plug home while it rubs a wall would.

World frame: robot base at the origin, table top at z = 0, the task area centred at TASK_CENTRE.
Frames of the TCP and the pads: see sim/robot.py.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import pybullet as p

from schema import ACTION_DIM, CAMERAS, CONTROL_HZ, DIGITS, PHYSICS_HZ, PROPRIO_REFERENCE_QUAT, SENSORS, SKIN_HZ, window
from sim import cameras, robot

# --- every tunable, with units ----------------------------------------------------------------
SUBSTEPS = 4  # engine steps per 240 Hz physics step -> 960 Hz (REFERENCE 4: 0.01 mm penetration)
SOLVER_ITERATIONS = 100  # per substep
GRAVITY = 9.81  # m/s^2
STIFFNESS_POS = 8000.0  # N/m     Cartesian stiffness of the arm controller
STIFFNESS_ROT = 150.0  # N m/rad
DAMPING_POS = 150.0  # 1/s     damping rate, scaled by the arm's task-space inertia
DAMPING_ROT = 150.0  # 1/s
NULL_STIFFNESS = 25.0  # 1/s^2   pull of the redundant joint toward the rest posture
NULL_DAMPING = 10.0  # 1/s
LEAD_POS = 0.0015  # m    the target never leads the actual TCP by more, in xy and in z (-> ~12 N each)
LEAD_ROT = 0.02  # rad
SPEED_POS = 0.10  # m/s  cap on the target's speed (the real arm was teleoperated slowly)
SPEED_ROT = 0.8  # rad/s
GRIP_FORCE = 15.0  # N    default squeeze of each finger
FINGER_SPEED = 0.10  # m/s  per finger
GEAR_FORCE = 500.0  # N    strength of the constraint tying the fingers together
TIP_FRICTION = 1.2  # fingertip silicone / gel (REFERENCE 4: 1-1.5 with frictionAnchor)
TABLE_FRICTION = 0.5
STALE_NORMAL_COS = float(np.cos(np.radians(3.0)))  # a tip contact whose normal is 3 deg off the tip's: remade
GRASP_GAP = 0.0003  # m    fingertip clearance to the object before closing in grasp()
GRASP_SETTLE = 0.3  # s    settling time after closing in grasp()

# --- scene -------------------------------------------------------------------------------------
TABLE_Z = 0.0  # m, table top
TASK_CENTRE = (0.45, 0.0)  # m, centre of the task area (fixtures live in x 0.30..0.60, y -0.25..0.25)
TABLE_CENTRE, TABLE_HALF = (0.35, 0.0, -0.02), (0.65, 0.65, 0.02)  # m
TABLE_COLOUR = (0.62, 0.5, 0.38, 1)
RESET_TCP = ((TASK_CENTRE[0], TASK_CENTRE[1], 0.20), (1.0, 0.0, 0.0, 0.0))  # pos, quat xyzw: fingers down

STEPS_PER_CONTROL = PHYSICS_HZ // CONTROL_HZ  # 24
SKIN_WINDOW = window(SKIN_HZ)  # 10 skin intervals per control step
# Each skin sample reads the contacts at the last physics step of its 10 ms interval, as a
# magnetometer conversion samples the field; the skin model is nonlinear, so contact lists of
# several steps cannot be averaged. Physics step i (1-based in a control step) -> interval k.
SKIN_SAMPLE_STEPS = {((k + 1) * PHYSICS_HZ) // SKIN_HZ: k for k in range(SKIN_WINDOW)}
DT = 1.0 / PHYSICS_HZ  # s, one physics step: contacts, callbacks
DT_SUB = DT / SUBSTEPS  # s, one engine step: the controller updates its torques every engine step
STIFFNESS = np.array([STIFFNESS_POS] * 3 + [STIFFNESS_ROT] * 3)
DAMPING = np.array([DAMPING_POS] * 3 + [DAMPING_ROT] * 3)
EFFORTS = np.array(robot.JOINT_EFFORTS)  # N m, torque limits of the arm joints


# --- rotations (small pure helpers; quaternions are xyzw like PyBullet's) -----------------------
def _norm(v: np.ndarray) -> float:
    return math.sqrt(float(v @ v))  # np.linalg.norm costs ~3x more; this runs ~10 times a substep


def rotvec_to_matrix(rv) -> np.ndarray:
    rv = np.asarray(rv, float)
    angle = _norm(rv)
    if angle < 1e-12:
        return np.eye(3)
    k = rv / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def matrix_to_rotvec(r: np.ndarray) -> np.ndarray:
    x, y, z, w = matrix_to_quat(r)
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return np.zeros(3)
    return np.array([x, y, z]) * (2 * math.atan2(s, w) / s)


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternion xyzw with w >= 0."""
    t = np.trace(r)
    if t > 0:
        s = 2 * math.sqrt(1 + t)
        q = np.array([(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4])
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2 * math.sqrt(1 + r[i, i] - r[j, j] - r[k, k])
        q = np.zeros(4)
        q[i], q[j], q[k], q[3] = s / 4, (r[j, i] + r[i, j]) / s, (r[k, i] + r[i, k]) / s, (r[k, j] - r[j, k]) / s
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def quat_to_matrix(q) -> np.ndarray:
    return np.array(p.getMatrixFromQuaternion(list(q))).reshape(3, 3)


def _toward(current: np.ndarray, goal: np.ndarray, max_step: float) -> np.ndarray:
    d = goal - current
    n = _norm(d)
    return goal.copy() if n <= max_step else current + d * (max_step / n)


def _limit_lead(target: np.ndarray, actual: np.ndarray, max_lead: float) -> np.ndarray:
    """target, moved toward actual until it is at most max_lead away."""
    d = target - actual
    n = _norm(d)
    return target if n <= max_lead else actual + d * (max_lead / n)


def _fade(lead_fraction: float) -> float:
    """Velocity feedforward gain: 1 while the target leads by under half the cap, 0 at the cap."""
    return min(1.0, max(0.0, 2.0 - 2.0 * lead_fraction))


def _limit_lead_pos(target: np.ndarray, actual: np.ndarray, v_target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The position target capped to LEAD_POS sideways (xy) and vertically (z), each on its own,
    and its velocity feedforward faded by each part's own lead."""
    side = _limit_lead(target[:2], actual[:2], LEAD_POS)
    up = actual[2] + min(LEAD_POS, max(-LEAD_POS, float(target[2] - actual[2])))  # runs every engine step
    fade_side, fade_up = _fade(_norm(side - actual[:2]) / LEAD_POS), _fade(abs(up - actual[2]) / LEAD_POS)
    return np.array([side[0], side[1], up]), v_target * np.array([fade_side, fade_side, fade_up])


class PadContacts(NamedTuple):
    """A pad's contacts in the skin pad's frame, one entry per contact point."""

    rows: np.ndarray  # (N, 5) [x_mm, y_mm, normal_N, shear_x_N, shear_y_N]: see contact_rows
    bodies: np.ndarray  # (N,) the touching body's id
    z_mm: np.ndarray  # (N,) the point's height along the pad normal
    normal_z: np.ndarray  # (N,) pad-z component of the normal force's direction on the pad (-1: pressed into it)


def contact_rows(points, pad: tuple[int, int], origin, rot_world_to_pad: np.ndarray) -> PadContacts:
    """PyBullet contact points, unfiltered (in the engine's own body order) -> those touching pad (body, link).

    Rows: where the contact lies on the pad, in the pad frame (mm), and what the object exerts ON the pad:
    the normal force presses into the pad (>= 0), the shear is the friction force on the pad's surface in
    pad x, y. The engine's order matters: a query filtered on the pad as body A flips the normal of a pair
    the engine holds the other way round but not its friction directions (a pinched usb stick's wrench
    balanced only in the engine's order), so the friction on the pad is +friction where the pad is the
    engine's body A and -friction where it is its body B.
    """
    hits = [(c, 1.0) for c in points if (c[1], c[3]) == pad] + [(c, -1.0) for c in points if (c[2], c[4]) == pad]
    if not hits:
        return PadContacts(np.zeros((0, 5)), np.zeros(0, int), np.zeros(0), np.zeros(0))
    sign = np.array([s for _, s in hits])
    pos = np.array([c[5] if s > 0 else c[6] for c, s in hits]) - origin
    # the engine's contactNormalOnB pushes its body A: the normal force on the pad is +n if the pad is A
    normal_dir = sign[:, None] * np.array([c[7] for c, _ in hits]) @ rot_world_to_pad.T
    friction = (np.array([c[10] for c, _ in hits])[:, None] * np.array([c[11] for c, _ in hits])
                + np.array([c[12] for c, _ in hits])[:, None] * np.array([c[13] for c, _ in hits]))
    shear = sign[:, None] * friction @ rot_world_to_pad.T
    local = pos @ rot_world_to_pad.T * 1000.0
    normal = np.array([c[9] for c, _ in hits])
    rows = np.column_stack([local[:, 0], local[:, 1], normal, shear[:, 0], shear[:, 1]])
    bodies = np.array([c[2] if s > 0 else c[1] for c, s in hits])
    return PadContacts(rows, bodies, local[:, 2], normal_dir[:, 2])


def resolve_pinch(own: np.ndarray, other: np.ndarray, gap_mm: float) -> np.ndarray:
    """The skin pad's rows from a pinched object, loaded as two equal compliant pads would load them.

    own, other: (N, 5), (M, 5) rows of the object on the skin pad and on the facing pad, both in the skin
    pad's frame; gap_mm: how far the facing pad's points lie along the skin pad's normal. Two rigid pads
    squeezing a rigid object fix the wrench they apply together, not how they share it: shifting both
    pads' forces along the pad, or shearing the two pads against each other with the tilt that balances it,
    changes nothing the object feels, and Bullet leaves those splits wherever its solver found them (a
    usb stick's pads swapped 4 N of opposed shear mid-air), as it leaves which of the patch's vertices its
    manifold keeps (one replaced by an inner point moved a stick's reading by 387 uT mid-air). Equal
    compliant pads under a rigid face share the wrench one way: each carries half the pair's shear, and the
    pressure is linear over the patch, the object's tilt loading one pad's side as it unloads the other's,
    so both centres of pressure sit off the patch's centre by equal and opposite amounts that carry the
    pair's in-plane moment. Returned: the patch (the box around both pads' points) as its four corners,
    carrying the skin pad's normal force as that linear pressure (clipped at zero where it would pull:
    lift-off) and half the pair's shear spread with it.
    """
    f_own, f_other = own[:, 2].sum(), other[:, 2].sum()
    if f_own <= 0.0 or f_other <= 0.0:
        return own
    both = np.concatenate([own[:, :2], other[:, :2]])
    (x0, y0), (x1, y1) = both.min(0), both.max(0)
    corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    centre = corners.mean(0)  # moments about the mid-plane here
    shear, shear_other = own[:, 3:5].sum(0), other[:, 3:5].sum(0)

    def moment(rows, shear):  # N mm: the torque the pad's forces put on the object about there, as (-tau_y, tau_x)
        return (rows[:, :2] - centre).T @ rows[:, 2] - gap_mm / 2 * shear

    offset = (moment(own, shear) - moment(other, shear_other)) / (f_own + f_other)
    u = corners - centre
    weights = np.clip(f_own / 4 + u @ (np.linalg.pinv(u.T @ u) @ (f_own * offset)), 0.0, None)
    weights *= f_own / weights.sum()
    return np.column_stack([corners, weights, np.outer(weights / f_own, (shear + shear_other) / 2)])


@dataclass
class StepSamples:
    """What one 10 Hz control step saw, at each stream's own rate."""

    images: dict[str, np.ndarray] = field(default_factory=dict)  # camera -> (window, 128, 128, 3) uint8
    pad_contacts: list[np.ndarray] = field(default_factory=list)  # per 10 ms interval: (N, 5), see contact_rows
    pad_rot: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))  # per interval: world -> pad
    pad_t: np.ndarray = field(default_factory=lambda: np.zeros(0))  # per interval: sim time at its end (s)


class Workcell:
    """One PyBullet client (DIRECT) holding the table, the arm, the gripper and the cameras.

    sensors: tactile hardware, ("skin",) (AnySkin left, silicone right), ("digit",) (two DIGIT
    gels) or (). camera_hz: camera rate, a multiple of 10; 0 renders nothing (physics-only runs).
    """

    def __init__(self, sensors=("skin",), camera_hz: int = 30, seed: int = 0):
        sensors = tuple(sensors)
        bad = [s for s in sensors if s not in SENSORS]
        if bad:
            raise ValueError(f"unknown sensor {bad[0]!r}; allowed: {', '.join(SENSORS)}")
        if "skin" in sensors and "digit" in sensors:
            raise ValueError("skin and digit both need the fingertips; choose one")
        self.sensors = sensors
        self.camera_hz = int(camera_hz)
        self.camera_window = window(self.camera_hz) if self.camera_hz else 0
        # DIGIT frames are taken with the camera frames, so they share the camera window.
        self.image_streams = CAMERAS + (DIGITS if "digit" in sensors else ())
        if "digit" in sensors:
            from sim.digit import DigitModel  # lazy: only DIGIT runs need it

            self.digit = DigitModel(seed=seed)
        self.seed = seed
        self.client = p.connect(p.DIRECT)
        self.timers = {"physics": 0.0, "control": 0.0, "render": 0.0, "contacts": 0.0}  # wall s
        self.reset_scene()

    # --- scene --------------------------------------------------------------------------------
    def reset_scene(self) -> None:
        """A fresh physics world (table + robot at the reset pose); nothing carries over."""
        c = self.client
        p.resetSimulation(physicsClientId=c)
        # The substeps are stepped here rather than by numSubSteps so that the arm's torques are
        # recomputed on each: held over 4 substeps, the explicit damping terms diverge on the light wrist.
        p.setPhysicsEngineParameter(fixedTimeStep=DT_SUB, numSubSteps=1, numSolverIterations=SOLVER_ITERATIONS,
                                    deterministicOverlappingPairs=1, physicsClientId=c)
        p.setGravity(0, 0, -GRAVITY, physicsClientId=c)
        self.table = self.add_box(TABLE_HALF, TABLE_CENTRE, colour=TABLE_COLOUR, friction=TABLE_FRICTION)
        self.robot = robot.load(c, "digit" if "digit" in self.sensors else "skin")
        self.body = self.robot["body"]
        self.pad_link = self.robot["left_tip"]
        left, right = self.robot["fingers"]
        gear = p.createConstraint(self.body, left, self.body, right, p.JOINT_GEAR, [0, 1, 0], [0, 0, 0], [0, 0, 0],
                                  physicsClientId=c)
        # Both finger joints open with positive values, so ratio -1 makes them mirror each other.
        p.changeConstraint(gear, gearRatio=-1, maxForce=GEAR_FORCE, erp=0.2, physicsClientId=c)
        for tip in (self.robot["left_tip"], self.robot["right_tip"]):
            p.changeDynamics(self.body, tip, lateralFriction=TIP_FRICTION, frictionAnchor=1, physicsClientId=c)
        # Torque control needs PyBullet's default velocity motors off.
        p.setJointMotorControlArray(self.body, self.robot["arm"], p.VELOCITY_CONTROL, forces=[0.0] * 7,
                                    physicsClientId=c)
        self.time = 0.0
        self.grip_force = GRIP_FORCE
        self._callbacks = []
        self.reset_robot(*RESET_TCP, opening=2 * robot.FINGER_TRAVEL)

    def add_box(self, half_extents, pos, quat=(0, 0, 0, 1), mass: float = 0.0, colour=(0.7, 0.7, 0.7, 1),
                friction: float = 0.5) -> int:
        """A box body (mass 0 = static); returns its id."""
        c = self.client
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half_extents, physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half_extents, rgbaColor=colour, physicsClientId=c)
        body = p.createMultiBody(mass, col, vis, basePosition=pos, baseOrientation=quat, physicsClientId=c)
        p.changeDynamics(body, -1, lateralFriction=friction, physicsClientId=c)
        return body

    def add_step_callback(self, fn) -> None:
        """fn(world) runs after every physics step (1/240 s); cleared by reset_scene()."""
        self._callbacks.append(fn)

    def close(self) -> None:
        if self.client is not None:
            p.disconnect(self.client)
            self.client = None

    # --- robot state ----------------------------------------------------------------------------
    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Actual TCP (position m, quaternion xyzw with w >= 0) in the world."""
        s = p.getLinkState(self.body, self.robot["tcp"], computeForwardKinematics=True, physicsClientId=self.client)
        return np.array(s[4]), matrix_to_quat(quat_to_matrix(s[5]))

    def opening(self) -> float:
        """Distance between the two fingertip surfaces (m)."""
        return sum(p.getJointState(self.body, j, physicsClientId=self.client)[0] for j in self.robot["fingers"])

    def proprio(self) -> np.ndarray:
        """schema.PROPRIO_FIELDS: x, y, z, rotation vector from the fingers-down reference, gripper."""
        pos, quat = self.tcp_pose()
        rotvec = matrix_to_rotvec(quat_to_matrix(PROPRIO_REFERENCE_QUAT).T @ quat_to_matrix(quat))
        closed = 1.0 - self.opening() / (2 * robot.FINGER_TRAVEL)
        return np.concatenate([pos, rotvec, [min(1.0, max(0.0, closed))]]).astype(np.float32)

    def link_pose(self, link: int) -> tuple[np.ndarray, np.ndarray]:
        s = p.getLinkState(self.body, link, computeForwardKinematics=True, physicsClientId=self.client)
        return np.array(s[4]), np.array(s[5])

    def pad_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Pad frame origin (m) and rotation world -> pad (3x3: v_pad = R @ v_world)."""
        pos, quat = self.link_pose(self.pad_link)
        return pos, quat_to_matrix(quat).T

    def gel_poses(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """DIGIT hook: each fingertip's tip frame (pos, quat xyzw); +z out of the gel (sim/robot.py)."""
        return {"digit_left": self.link_pose(self.robot["left_tip"]),
                "digit_right": self.link_pose(self.robot["right_tip"])}

    def pad_contacts(self) -> np.ndarray:
        """Instantaneous contacts on the left pad, (N, 5) [x_mm, y_mm, normal_N, shear_x_N, shear_y_N], those of an
        object pinched against the right pad shared as compliant pads would share them (resolve_pinch)."""
        origin, rot = self.pad_pose()
        points = p.getContactPoints(physicsClientId=self.client)  # the engine's order: see contact_rows
        own = contact_rows(points, (self.body, self.pad_link), origin, rot)
        facing = contact_rows(points, (self.body, self.robot["right_tip"]), origin, rot)
        rows = []
        for body in dict.fromkeys(own.bodies.tolist()):  # in the engine's order: deterministic
            mine, theirs = own.bodies == body, facing.bodies == body
            r = own.rows[mine]
            # pinched: pressed into both pads' faces from between them, not touched by the tips' ends
            if theirs.any() and own.normal_z[mine].mean() < -0.9 and facing.normal_z[theirs].mean() > 0.9:
                gap = facing.z_mm[theirs].mean() - own.z_mm[mine].mean()
                r = resolve_pinch(r, facing.rows[theirs], gap)
            rows.append(r)
        return np.concatenate(rows) if rows else np.zeros((0, 5))

    def render(self, stream: str) -> np.ndarray:
        """One (128, 128, 3) frame of a camera or, with DIGIT tips, of a gel."""
        if stream in DIGITS:
            pos, quat = self.gel_poses()[stream]
            return self.digit.read(self.client, pos, quat, ignore=(self.body,))
        pos, quat = self.tcp_pose()
        return cameras.render(self.client, stream, pos, quat_to_matrix(quat))

    # --- commands -------------------------------------------------------------------------------
    def reset_robot(self, tcp_pos, tcp_quat, opening: float) -> None:
        """Teleport the arm (IK with limits and the rest pose) and the fingers (opening in m), at rest."""
        max_open = 2 * robot.FINGER_TRAVEL
        if not 0.0 <= opening <= max_open:
            raise ValueError(f"opening {opening} m is outside 0..{max_open} m")
        q, err = robot.solve_ik(self.client, self.robot, list(tcp_pos), list(tcp_quat))
        if err > 1e-3:
            raise ValueError(f"TCP position {tuple(tcp_pos)} is out of reach (IK misses by {err * 1000:.1f} mm)")
        for j, qj in zip(self.robot["arm"], q):
            p.resetJointState(self.body, j, qj, 0.0, physicsClientId=self.client)
        for j in self.robot["fingers"]:
            p.resetJointState(self.body, j, opening / 2, 0.0, physicsClientId=self.client)
        self._rest = np.array(q)  # the null-space pull keeps this posture
        pos, quat = self.tcp_pose()
        self._target_pos, self._target_rot = pos, quat_to_matrix(quat)
        self._goal_pos, self._goal_rot = pos.copy(), self._target_rot.copy()
        self._speed_pos, self._speed_rot = SPEED_POS, SPEED_ROT
        self._command_fingers(opening / 2)

    def grasp(self, body_id: int, obj_pos_in_tcp, obj_quat_in_tcp, force: float = GRIP_FORCE) -> None:
        """Teleport an object between the open fingers at a pose in the TCP frame and close on it.

        The fingers close to GRASP_GAP from the object, then squeeze with `force` (N per finger,
        kept for later steps) while the world settles for GRASP_SETTLE seconds.
        """
        if force <= 0:
            raise ValueError(f"grip force must be > 0 N, got {force}")
        c, travel = self.client, robot.FINGER_TRAVEL
        for j in self.robot["fingers"]:
            p.resetJointState(self.body, j, travel, 0.0, physicsClientId=c)
        tcp_pos, tcp_quat = self.tcp_pose()
        pos, quat = p.multiplyTransforms(tcp_pos.tolist(), tcp_quat.tolist(), list(obj_pos_in_tcp),
                                         list(obj_quat_in_tcp))
        p.resetBasePositionAndOrientation(body_id, pos, quat, physicsClientId=c)
        p.resetBaseVelocity(body_id, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        gaps = []
        for tip in (self.robot["left_tip"], self.robot["right_tip"]):
            pts = p.getClosestPoints(self.body, body_id, 2 * travel, linkIndexA=tip, physicsClientId=c)
            gaps.append(min((pt[8] for pt in pts), default=math.inf))
        if not math.isfinite(min(gaps)):
            raise ValueError(f"body {body_id} is not between the fingers at {tuple(obj_pos_in_tcp)} in the TCP frame")
        if min(gaps) < 0:
            raise ValueError(f"body {body_id} does not fit between the open fingers ({-min(gaps) * 1000:.1f} mm too wide)")
        q = max(0.0, travel - min(gaps) + GRASP_GAP)
        for j in self.robot["fingers"]:
            p.resetJointState(self.body, j, q, 0.0, physicsClientId=c)
        self.grip_force = float(force)
        self._command_fingers(0.0)
        self.settle(GRASP_SETTLE)

    def settle(self, seconds: float) -> None:
        """Run physics holding the current target (no samples)."""
        for _ in range(int(round(seconds * PHYSICS_HZ))):
            self._physics_step()

    def step(self, action) -> StepSamples:
        """One 10 Hz control step of the schema action (dx, dy, dz m; rx, ry, rz rad; gripper 0..1).

        The deltas are in the world frame and are added to the controller's current target; the
        target then moves toward that goal evenly over the step's 24 physics steps, speed- and
        lead-capped (what the caps cut off is dropped, not carried into the next step).
        """
        a = np.asarray(action, dtype=float).reshape(-1)
        if a.shape != (ACTION_DIM,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be {ACTION_DIM} finite numbers (dx, dy, dz, rx, ry, rz, gripper), got {action!r}")
        self._goal_pos = self._target_pos + a[:3]
        self._goal_rot = rotvec_to_matrix(a[3:6]) @ self._target_rot
        # Spread the move evenly over the control step, as a teleoperator's stream would be.
        self._speed_pos = min(SPEED_POS, float(np.linalg.norm(a[:3])) * CONTROL_HZ)
        self._speed_rot = min(SPEED_ROT, float(np.linalg.norm(a[3:6])) * CONTROL_HZ)
        self._command_fingers((1.0 - float(np.clip(a[6], 0.0, 1.0))) * robot.FINGER_TRAVEL)

        frames = {name: [] for name in self.image_streams} if self.camera_window else {}
        frame_steps = {(k + 1) * STEPS_PER_CONTROL // self.camera_window for k in range(self.camera_window)}
        contacts = [None] * SKIN_WINDOW
        pad_rot = np.zeros((SKIN_WINDOW, 3, 3))
        t0 = self.time
        self._refresh_tip_contacts()
        for i in range(1, STEPS_PER_CONTROL + 1):
            self._physics_step()
            if i in SKIN_SAMPLE_STEPS:
                tic = time.perf_counter()
                k = SKIN_SAMPLE_STEPS[i]
                contacts[k], pad_rot[k] = self.pad_contacts(), self.pad_pose()[1]
                self.timers["contacts"] += time.perf_counter() - tic
            if i in frame_steps:
                tic = time.perf_counter()
                for cam in frames:
                    frames[cam].append(self.render(cam))
                self.timers["render"] += time.perf_counter() - tic
        return StepSamples({cam: np.stack(f) for cam, f in frames.items()}, contacts, pad_rot,
                           t0 + np.arange(1, SKIN_WINDOW + 1) / SKIN_HZ)

    def snapshot(self) -> StepSamples:
        """The current state as if a control step had just ended without motion (for reset obs)."""
        images = ({name: np.stack([self.render(name)] * self.camera_window) for name in self.image_streams}
                  if self.camera_window else {})
        rows = self.pad_contacts()
        rot = self.pad_pose()[1]
        return StepSamples(images, [rows.copy() for _ in range(SKIN_WINDOW)], np.stack([rot] * SKIN_WINDOW),
                           self.time + np.zeros(SKIN_WINDOW))

    # --- internals --------------------------------------------------------------------------------
    def _command_fingers(self, q: float) -> None:
        for j in self.robot["fingers"]:
            p.setJointMotorControl2(self.body, j, p.POSITION_CONTROL, targetPosition=q, force=self.grip_force,
                                    maxVelocity=FINGER_SPEED, physicsClientId=self.client)

    def _refresh_tip_contacts(self) -> None:
        """Drop a fingertip's contacts whose normal has turned away from the tip's; the next step makes them afresh.

        With frictionAnchor, Bullet keeps a sticking contact point, normal included, rather than replace it
        with the one it finds each step (btPersistentManifold::replaceContactPoint keeps an anchored point
        while its friction is inside the Coulomb cone; bullet3 issue #2646 shows such stale box-box normals).
        A held object turned with the hand is then squeezed along the old normal: a free card turned 17 deg
        with the hand loaded the pad with 8.7 N of shear instead of 2.4 N, and kept it, so the skin read a yaw
        turn as a press. A contact made afresh can settle the split of the squeeze between the two pads
        differently (rigid contact leaves it open): a usb stick's pad shear jumped by ~4 N when remade during a
        move. So only contacts more than STALE_NORMAL_COS off are remade: at 1 deg the small turns of every
        plug and usb episode were remade too, and the skin probe fell from 96.6 to 87.0 % on plug; at 3 deg
        plug reads as before and the card probe on seed 2000 rose from 79.4 to 97.6 % (with the card expert's
        lighter wall-top press).
        """
        for tip in (self.robot["left_tip"], self.robot["right_tip"]):
            normal = quat_to_matrix(self.link_pose(tip)[1])[:, 2]  # the tip frame's z is its surface normal
            pts = p.getContactPoints(bodyA=self.body, linkIndexA=tip, physicsClientId=self.client)
            for body, link in {(c[2], c[4]) for c in pts if abs(np.dot(c[7], normal)) < STALE_NORMAL_COS}:
                p.setCollisionFilterPair(self.body, body, tip, link, 0, physicsClientId=self.client)
                p.setCollisionFilterPair(self.body, body, tip, link, 1, physicsClientId=self.client)

    def _physics_step(self) -> None:
        tic = time.perf_counter()
        self._update_arm_model()
        self.timers["control"] += time.perf_counter() - tic
        for _ in range(SUBSTEPS):
            tic = time.perf_counter()
            self._apply_arm_torques()
            toc = time.perf_counter()
            p.stepSimulation(physicsClientId=self.client)
            self.timers["control"] += toc - tic
            self.timers["physics"] += time.perf_counter() - toc
        self.time += DT
        for fn in self._callbacks:
            fn(self)

    def _update_arm_model(self) -> None:
        """Once per physics step: Jacobian, task-space inertia, and the slow torques (gravity,
        Coriolis, posture). The configuration barely moves within one 1/240 s step; the fast
        impedance terms are recomputed every substep in _apply_arm_torques."""
        c, body = self.client, self.body
        states = p.getJointStates(body, self.robot["movable"], physicsClientId=c)
        q = [s[0] for s in states]
        qd = [s[1] for s in states]
        zeros = [0.0] * len(q)
        lin, ang = p.calculateJacobian(body, self.robot["tcp"], [0, 0, 0], q, zeros, zeros, physicsClientId=c)
        jac = np.vstack([np.array(lin)[:, :7], np.array(ang)[:, :7]])
        mass = np.array(p.calculateMassMatrix(body, q, physicsClientId=c))[:7, :7]
        bias = np.array(p.calculateInverseDynamics(body, q, qd, zeros, physicsClientId=c)[:7])
        # Stiffness is physical (N/m, so force = K x lead), damping is scaled by the task-space
        # inertia: the arm's inertia spans 1e-3 (wrist) to ~8 kg, and a fixed damping gain is either
        # explicit-unstable on the wrist or leaves whole-arm modes ringing.
        mass_inv = np.linalg.inv(mass)
        task_inertia = np.linalg.inv(jac @ mass_inv @ jac.T + 1e-6 * np.eye(6))
        # Dynamically consistent null space: a pull toward the rest posture that moves no TCP.
        null = np.eye(7) - jac.T @ (mass_inv @ jac.T @ task_inertia).T
        posture = mass @ (NULL_STIFFNESS * (self._rest - np.array(q[:7])) - NULL_DAMPING * np.array(qd[:7]))
        self._arm_model = jac, task_inertia, null @ posture + bias

    def _apply_arm_torques(self) -> None:
        """Advance the target (speed and lead caps) and apply the impedance torques for one engine step."""
        s = p.getLinkState(self.body, self.robot["tcp"], computeLinkVelocity=True, computeForwardKinematics=True,
                           physicsClientId=self.client)
        x, rot, v, w = np.array(s[4]), quat_to_matrix(s[5]), np.array(s[6]), np.array(s[7])

        # The target walks toward the goal at the capped speed but never leads the actual pose by
        # more than the lead cap. Its velocity feedforward fades out as the lead grows: blocked by a
        # contact, the arm then presses with the stiffness x lead alone (<= ~12 N), not also with a
        # damping force that would push on toward a target still "moving".
        prev_pos, prev_rot = self._target_pos, self._target_rot
        pos = _toward(prev_pos, self._goal_pos, self._speed_pos * DT_SUB)
        v_target = (pos - prev_pos) / DT_SUB
        pos, v_target = _limit_lead_pos(pos, x, v_target)
        turn = _toward(np.zeros(3), matrix_to_rotvec(self._goal_rot @ prev_rot.T), self._speed_rot * DT_SUB)
        turned = rotvec_to_matrix(turn) @ prev_rot if turn.any() else prev_rot
        lead = _limit_lead(matrix_to_rotvec(turned @ rot.T), np.zeros(3), LEAD_ROT)
        w_target = turn / DT_SUB * _fade(_norm(lead) / LEAD_ROT)
        self._target_pos, self._target_rot = pos, rotvec_to_matrix(lead) @ rot

        jac, task_inertia, slow_torques = self._arm_model
        error = np.concatenate([pos - x, lead])
        rate_error = np.concatenate([v_target - v, w_target - w])
        wrench = STIFFNESS * error + task_inertia @ (DAMPING * rate_error)
        tau = np.clip(jac.T @ wrench + slow_torques, -EFFORTS, EFFORTS)
        p.setJointMotorControlArray(self.body, self.robot["arm"], p.TORQUE_CONTROL, forces=tau.tolist(),
                                    physicsClientId=self.client)
