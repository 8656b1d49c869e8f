"""UFactory xArm 7 with the xArm gripper, generated in code from the published numbers.

No robot files are vendored: `urdf_text()` writes a URDF from the tables below (joint origins,
limits, efforts, masses from the public xArm 7 description; REFERENCE section 3) with
cylinders for the arm links and boxes for the gripper. Masses are the published ones; inertias
are a plausible solid-cylinder approximation (the published ones belong to the real meshes).

Frames (all right-handed):
- base: origin on the table top under joint 1, z up.
- flange: the frame of link7 (its z is the joint 7 axis).
- TCP: 0.172 m along the flange z. +z points along the fingers (down at the reset pose), the
  fingers close along the TCP y axis, the LEFT finger sits on +y.
- pad frame (the LEFT fingertip; the AnySkin skin model works in it): origin on the silicone
  surface over the centre magnetometer (the centre of the 20 x 20 mm sensing area),
  +z = outward pad normal (out of the pad toward the held object, i.e. -y_tcp),
  +y = toward the `up` chip = toward the palm (-z_tcp, up in the world at the reset pose),
  +x = toward the `right` chip = -x_tcp (so that x, y, z is right-handed).
  The right fingertip carries the mirror frame (+z = +y_tcp, +y = -z_tcp, +x = +x_tcp).
"""
from __future__ import annotations

import math
import os
import tempfile

import numpy as np
import pybullet as p

# --- the published xArm 7 numbers ------------------------------------------------------
# (xyz, rpy) of each joint's origin in its parent's frame; every joint turns about its local z.
JOINT_ORIGINS = (
    ((0.0, 0.0, 0.267), (0.0, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), (-math.pi / 2, 0.0, 0.0)),
    ((0.0, -0.293, 0.0), (math.pi / 2, 0.0, 0.0)),
    ((0.0525, 0.0, 0.0), (math.pi / 2, 0.0, 0.0)),
    ((0.0775, -0.3425, 0.0), (math.pi / 2, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), (math.pi / 2, 0.0, 0.0)),
    ((0.076, 0.097, 0.0), (-math.pi / 2, 0.0, 0.0)),
)
TWO_PI = 2 * math.pi
JOINT_LIMITS = ((-TWO_PI, TWO_PI), (-2.059, 2.094), (-TWO_PI, TWO_PI), (-0.192, 3.927),
                (-TWO_PI, TWO_PI), (-1.693, math.pi), (-TWO_PI, TWO_PI))  # rad
JOINT_EFFORTS = (50.0, 50.0, 30.0, 30.0, 30.0, 20.0, 20.0)  # N m
# The published joint damping (10, 10, 5, 5, 5, 2, 2 N m s/rad) is NOT put in the URDF: PyBullet
# applies URDF damping explicitly once per 240 Hz step, which diverges on the light wrist carrying
# the gripper (measured: joint speeds hit 100 rad/s within 0.2 s). The controller damps instead.
JOINT_MAX_SPEED = 3.14  # rad/s
BASE_MASS = 0.886  # kg
LINK_MASSES = (2.382, 1.869, 1.638, 1.727, 1.320, 1.325, 0.17)  # kg, link1..link7
LINK_RADII = (0.06, 0.05, 0.05, 0.045, 0.045, 0.04, 0.04, 0.035)  # m, base, link1..link7 (ours)

# A rest pose well clear of the table and of the limits (all-zero puts the TCP under the table).
REST_POSE = (0.0, -0.2, 0.0, 0.8, 0.0, 1.0, 0.0)

# --- gripper -----------------------------------------------------------------------------
TCP_OFFSET = 0.172  # m, flange -> TCP along the flange z
FINGER_TRAVEL = 0.0425  # m per finger: 85 mm stroke between the two fingertip surfaces
GRIPPER_MASS = 0.542  # kg (body)
FINGER_MASS = 0.03  # kg each (ours)
GRIPPER_BODY = (0.07, 0.13, 0.10)  # m: x, y extent and height of the body below the flange
FINGER_PLATE = 0.008  # m, rigid finger thickness behind the tip
# The tips stand this far below the plates' bottom ends, as a real pad wraps the finger's end: pressing down
# with the fingertips (the book task) then loads the tips (friction TIP_FRICTION, and the skin feels it),
# not the hard plates (default friction 0.5: the finger slid off a pressed book within a few degrees).
TIP_PROUD = 0.001  # m
# Fingertip shapes: (width along pad x, height along pad y, silicone/gel thickness), metres.
# The AnySkin sensing area is 20 x 20 mm; a DIGIT gel is about 20 x 30 mm.
TIPS = {"skin": (0.020, 0.020, 0.0025), "digit": (0.020, 0.030, 0.003)}

ARM_COLOUR = (0.92, 0.92, 0.92, 1)
GRIPPER_COLOUR = (0.25, 0.25, 0.27, 1)
SKIN_COLOUR = (0.05, 0.05, 0.05, 1)
TIP_COLOUR = (0.55, 0.58, 0.62, 1)

ARM_LINKS = tuple(f"link{i}" for i in range(1, 8))
ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("left_finger_joint", "right_finger_joint")
TCP_LINK, LEFT_TIP_LINK, RIGHT_TIP_LINK, FLANGE_LINK = "tcp", "left_tip", "right_tip", "link7"

# Tip frames in the TCP frame: rotation matrices whose columns are the tip's x, y, z axes (see above).
LEFT_TIP_AXES = np.array([[-1.0, 0, 0], [0, 0, -1], [0, -1, 0]]).T
RIGHT_TIP_AXES = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]).T


def rpy_from_matrix(r: np.ndarray) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll)) of a rotation matrix."""
    pitch = math.asin(-max(-1.0, min(1.0, r[2, 0])))
    return math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])


def _fmt(v) -> str:
    return " ".join(f"{x:.9g}" for x in v)


def _cylinder_along(d) -> tuple[tuple[float, ...], tuple[float, float, float], float]:
    """Origin xyz, rpy and length of a cylinder from 0 to vector d (URDF cylinders lie along z)."""
    d = np.asarray(d, float)
    length = float(np.linalg.norm(d))
    pitch = math.atan2(math.hypot(d[0], d[1]), d[2])
    yaw = math.atan2(d[1], d[0])
    return tuple(d / 2), (0.0, pitch, yaw), length


def _shapes(shapes, colour) -> str:
    """URDF visual + identical collision elements for [(kind, dims, xyz, rpy)]."""
    out = []
    for kind, dims, xyz, rpy in shapes:
        geom = (f'<cylinder radius="{dims[0]:.9g}" length="{dims[1]:.9g}"/>' if kind == "cylinder"
                else f'<box size="{_fmt(dims)}"/>')
        origin = f'<origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/>'
        out.append(f'<visual>{origin}<geometry>{geom}</geometry>'
                   f'<material name="c{_fmt(colour).replace(" ", "_")}"><color rgba="{_fmt(colour)}"/></material></visual>')
        out.append(f"<collision>{origin}<geometry>{geom}</geometry></collision>")
    return "".join(out)


def _link(name, mass, com, inertia, shapes=(), colour=ARM_COLOUR) -> str:
    i = inertia
    return (f'<link name="{name}"><inertial><origin xyz="{_fmt(com)}"/><mass value="{mass:.9g}"/>'
            f'<inertia ixx="{i:.9g}" iyy="{i:.9g}" izz="{i:.9g}" ixy="0" ixz="0" iyz="0"/></inertial>'
            f"{_shapes(shapes, colour)}</link>")


def _arm_link(name, mass, radius, child_offset) -> str:
    """A motor cylinder on the joint axis plus a cylinder out to the next joint's origin."""
    shapes = [("cylinder", (radius, 2.2 * radius), (0, 0, 0), (0, 0, 0))]
    length = float(np.linalg.norm(child_offset))
    com = (0.0, 0.0, 0.0)
    if length > 1e-9:
        xyz, rpy, length = _cylinder_along(child_offset)
        shapes.append(("cylinder", (0.8 * radius, length), xyz, rpy))
        com = xyz
    inertia = mass * (radius**2 / 2 + length**2 / 12)  # isotropic solid-cylinder estimate
    return _link(name, mass, com, inertia, shapes)


def _tip_link(name, tip) -> str:
    """A fingertip pad whose link frame IS the tip frame: the layer lies under its surface (z <= 0)."""
    w, h, t = tip
    colour = SKIN_COLOUR if name == LEFT_TIP_LINK else TIP_COLOUR
    return _link(name, 0.005, (0, 0, -t / 2), 1e-6, [("box", (w, h, t), (0, 0, -t / 2), (0, 0, 0))], colour)


def _finger_link(name, side, tip) -> str:
    """Rigid finger plate behind the tip, from the tip's top edge up to the gripper body."""
    w, h, t = tip
    body_bottom = GRIPPER_BODY[2] - TCP_OFFSET  # TCP z of the body's underside (negative)
    top, bottom = body_bottom, h / 2 - TIP_PROUD
    y = side * (t + FINGER_PLATE / 2)
    shape = ("box", (w, FINGER_PLATE, bottom - top), (0, y, (top + bottom) / 2), (0, 0, 0))
    return _link(name, FINGER_MASS, shape[2], 1e-5, [shape], GRIPPER_COLOUR)


def _joint(name, kind, parent, child, xyz=(0, 0, 0), rpy=(0, 0, 0), axis=None, limits=None) -> str:
    out = f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
    out += f'<origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/>'
    if axis is not None:
        out += f'<axis xyz="{_fmt(axis)}"/>'
    if limits is not None:
        lo, hi, effort, speed = limits
        out += f'<limit lower="{lo:.9g}" upper="{hi:.9g}" effort="{effort:.9g}" velocity="{speed:.9g}"/>'
    return out + "</joint>"


def urdf_text(tip: str = "skin") -> str:
    """The whole robot as URDF text. tip: 'skin' (AnySkin left, silicone right) or 'digit' (two gels)."""
    if tip not in TIPS:
        raise ValueError(f"unknown fingertip {tip!r}; allowed: {', '.join(TIPS)}")
    shape = TIPS[tip]
    parts = ['<?xml version="1.0"?><robot name="xarm7_gripper">']
    base_len = JOINT_ORIGINS[0][0][2]
    parts.append(_link("link_base", BASE_MASS, (0, 0, base_len / 2), BASE_MASS * LINK_RADII[0] ** 2 / 2,
                       [("cylinder", (LINK_RADII[0], base_len), (0, 0, base_len / 2), (0, 0, 0))]))
    parent = "link_base"
    for i, (link, joint) in enumerate(zip(ARM_LINKS, ARM_JOINTS)):
        child_offset = JOINT_ORIGINS[i + 1][0] if i + 1 < len(JOINT_ORIGINS) else (0, 0, 0)
        parts.append(_arm_link(link, LINK_MASSES[i], LINK_RADII[i + 1], child_offset))
        xyz, rpy = JOINT_ORIGINS[i]
        lo, hi = JOINT_LIMITS[i]
        parts.append(_joint(joint, "revolute", parent, link, xyz, rpy, (0, 0, 1),
                            (lo, hi, JOINT_EFFORTS[i], JOINT_MAX_SPEED)))
        parent = link
    bx, by, bz = GRIPPER_BODY
    parts.append(_link("gripper_base", GRIPPER_MASS, (0, 0, bz / 2), GRIPPER_MASS * (bx**2 + by**2) / 12,
                       [("box", (bx, by, bz), (0, 0, bz / 2), (0, 0, 0))], GRIPPER_COLOUR))
    parts.append(_joint("gripper_fix", "fixed", FLANGE_LINK, "gripper_base"))
    # The TCP is a massless-in-effect marker link, so its frame can be queried and IK'd directly.
    parts.append(_link(TCP_LINK, 1e-4, (0, 0, 0), 1e-8))
    parts.append(_joint("tcp_fix", "fixed", "gripper_base", TCP_LINK, (0, 0, TCP_OFFSET)))
    for side, joint, finger, tip_link, axes in ((1, FINGER_JOINTS[0], "left_finger", LEFT_TIP_LINK, LEFT_TIP_AXES),
                                               (-1, FINGER_JOINTS[1], "right_finger", RIGHT_TIP_LINK, RIGHT_TIP_AXES)):
        # Finger frames sit at the TCP; joint value q is the tip surface's distance from the TCP plane.
        parts.append(_finger_link(finger, side, shape))
        parts.append(_joint(joint, "prismatic", "gripper_base", finger, (0, 0, TCP_OFFSET), (0, 0, 0),
                            (0, side, 0), (0.0, FINGER_TRAVEL, 100.0, 0.2)))
        parts.append(_tip_link(tip_link, shape))
        parts.append(_joint(tip_link + "_fix", "fixed", finger, tip_link, (0, 0, 0), rpy_from_matrix(axes)))
    parts.append("</robot>")
    return "".join(parts)


def load(client: int, tip: str = "skin") -> dict:
    """Load the robot into a PyBullet client; returns its body id and link/joint indices by role."""
    fd, path = tempfile.mkstemp(suffix=".urdf", prefix="xarm7_")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(urdf_text(tip))
        body = p.loadURDF(path, useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=client)
    finally:
        os.unlink(path)
    index = {}
    for j in range(p.getNumJoints(body, physicsClientId=client)):
        info = p.getJointInfo(body, j, physicsClientId=client)
        index[info[1].decode()] = j  # joint name -> index (== its child link index)
        index[info[12].decode()] = j  # link name -> index
    movable = [j for j in range(p.getNumJoints(body, physicsClientId=client))
               if p.getJointInfo(body, j, physicsClientId=client)[2] != p.JOINT_FIXED]
    return {"body": body, "arm": [index[n] for n in ARM_JOINTS], "fingers": [index[n] for n in FINGER_JOINTS],
            "movable": movable, "tcp": index[TCP_LINK], "flange": index[FLANGE_LINK],
            "left_tip": index[LEFT_TIP_LINK], "right_tip": index[RIGHT_TIP_LINK]}


def solve_ik(client: int, robot: dict, pos, quat, rest=REST_POSE, tries: int = 4) -> tuple[np.ndarray, float]:
    """Arm joints that put the TCP at (pos, quat xyzw), within the joint limits, near `rest`.

    The first call is PyBullet's null-space IK (limits + rest pose pick the arm's posture); its
    rest-pose pull leaves a residual of up to ~1 mm, so later calls refine from the current answer
    with plain IK, which stays in that posture. Leaves the arm at the answer.
    Returns (joints (7,), position error in m).
    """
    body, arm, fingers = robot["body"], robot["arm"], robot["fingers"]
    finger_q = [p.getJointState(body, j, physicsClientId=client)[0] for j in fingers]
    lower = [lo for lo, _ in JOINT_LIMITS] + [0.0, 0.0]
    upper = [hi for _, hi in JOINT_LIMITS] + [FINGER_TRAVEL] * 2
    null_space = dict(lowerLimits=lower, upperLimits=upper, jointRanges=[hi - lo for lo, hi in zip(lower, upper)],
                      restPoses=list(rest) + finger_q)
    for j, q in zip(arm, rest):
        p.resetJointState(body, j, q, physicsClientId=client)
    best, best_err = None, math.inf
    for k in range(tries):
        sol = p.calculateInverseKinematics(body, robot["tcp"], pos, quat, maxNumIterations=200, residualThreshold=1e-8,
                                           physicsClientId=client, **(null_space if k == 0 else {}))
        q = np.clip(np.array(sol[:7]), lower[:7], upper[:7])
        for j, qj in zip(arm, q):
            p.resetJointState(body, j, qj, physicsClientId=client)
        reached = p.getLinkState(body, robot["tcp"], computeForwardKinematics=True, physicsClientId=client)[4]
        err = float(np.linalg.norm(np.subtract(reached, pos)))
        if err < best_err:
            best, best_err = q, err
        if err < 1e-6:
            break
    for j, qj in zip(arm, best):
        p.resetJointState(body, j, qj, physicsClientId=client)
    return best, best_err
