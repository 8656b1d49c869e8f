"""Shared pieces of the tasks: compound-box bodies, holes as gaps between boxes, pose math, contact depth.

Why boxes: PyBullet's concave triangle meshes block holes below ~0.7 mm clearance and convex meshes carry a
~0.85 mm collision margin (REFERENCE section 4), so every hole and slot here is the gap left between boxes,
and every collision feature is >= 2 mm thick (thinner ones are pushed through walls by the solver).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

MM = 1e-3

WHITE = (0.92, 0.92, 0.9, 1.0)
BLACK = (0.08, 0.08, 0.09, 1.0)
GREY = (0.55, 0.56, 0.58, 1.0)
DARK = (0.25, 0.26, 0.28, 1.0)
METAL = (0.78, 0.74, 0.6, 1.0)
RED = (0.8, 0.12, 0.1, 1.0)


@dataclass(frozen=True)
class Box:
    """One box of a compound body: half extents and centre in the body frame (m)."""
    half: tuple[float, float, float]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rgba: tuple[float, float, float, float] = GREY
    collide: bool = True  # False: seen, not felt (a thinner visual skin over a >= 2 mm collision core)
    visual: bool = True  # False: felt, not seen


MAX_SHAPES = 16  # PyBullet silently drops the children of a shape array beyond 16


def _shape_arrays(client: int, boxes: list[Box]) -> tuple[int, int, list[Box]]:
    col = [b for b in boxes if b.collide]
    vis = [b for b in boxes if b.visual]
    cid = p.createCollisionShapeArray([p.GEOM_BOX] * len(col), halfExtents=[b.half for b in col],
                                      collisionFramePositions=[b.pos for b in col],
                                      physicsClientId=client) if col else -1
    vid = p.createVisualShapeArray([p.GEOM_BOX] * len(vis), halfExtents=[b.half for b in vis],
                                   visualFramePositions=[b.pos for b in vis], physicsClientId=client) if vis else -1
    return cid, vid, vis


def compound_body(client: int, boxes: list[Box], pos, quat=(0, 0, 0, 1), mass: float = 0.0,
                  friction: float = 0.8) -> int:
    """One rigid body made of boxes.

    A shape array holds at most 16 boxes, so a static fixture with more is split into fixed, massless links
    (all at the base frame); a moving body must fit in one array, so that its mass and inertia are one base's.
    """
    groups = [boxes[i:i + MAX_SHAPES] for i in range(0, len(boxes), MAX_SHAPES)]
    if mass > 0 and len(groups) > 1:
        raise ValueError(f"a moving body takes at most {MAX_SHAPES} boxes, got {len(boxes)}")
    arrays = [_shape_arrays(client, g) for g in groups]
    n = len(arrays) - 1
    body = p.createMultiBody(mass, arrays[0][0], arrays[0][1], list(pos), list(quat),
                             linkMasses=[0.0] * n, linkCollisionShapeIndices=[a[0] for a in arrays[1:]],
                             linkVisualShapeIndices=[a[1] for a in arrays[1:]],
                             linkPositions=[[0, 0, 0]] * n, linkOrientations=[[0, 0, 0, 1]] * n,
                             linkInertialFramePositions=[[0, 0, 0]] * n,
                             linkInertialFrameOrientations=[[0, 0, 0, 1]] * n, linkParentIndices=[0] * n,
                             linkJointTypes=[p.JOINT_FIXED] * n, linkJointAxis=[[0, 0, 1]] * n,
                             physicsClientId=client)
    for link, (_, _, vis) in enumerate(arrays, start=-1):
        for i, b in enumerate(vis):
            p.changeVisualShape(body, link, shapeIndex=i, rgbaColor=b.rgba, physicsClientId=client)
        p.changeDynamics(body, link, lateralFriction=friction, physicsClientId=client)
    return body


def box_between(lo, hi, rgba=GREY, collide=True, visual=True) -> Box:
    """The box spanning corner lo to corner hi (body frame, m)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    if np.any(hi <= lo):
        raise ValueError(f"empty box {lo} .. {hi}")
    return Box(tuple((hi - lo) / 2), tuple((hi + lo) / 2), rgba, collide, visual)


def rect_minus_holes(outer, holes) -> list[tuple[float, float, float, float]]:
    """Cover rectangle outer=(x0, x1, y0, y1) minus the hole rectangles with few non-overlapping rectangles.

    Cut the plane at every hole edge, drop the cells inside a hole, and merge runs of kept cells along x
    (then identical runs along y) so that a plate with a few sockets stays a handful of boxes.
    """
    x0, x1, y0, y1 = outer
    for h in holes:
        if not (x0 < h[0] < h[1] < x1 and y0 < h[2] < h[3] < y1):
            raise ValueError(f"hole {h} not strictly inside {outer}")
    xs = sorted({x0, x1, *[v for h in holes for v in h[:2]]})
    ys = sorted({y0, y1, *[v for h in holes for v in h[2:]]})

    def in_hole(cx, cy):
        return any(h[0] < cx < h[1] and h[2] < cy < h[3] for h in holes)

    rows = []  # per y band: tuple of kept x runs
    for j in range(len(ys) - 1):
        cy = (ys[j] + ys[j + 1]) / 2
        runs, start = [], None
        for i in range(len(xs) - 1):
            keep = not in_hole((xs[i] + xs[i + 1]) / 2, cy)
            if keep and start is None:
                start = xs[i]
            if not keep and start is not None:
                runs.append((start, xs[i]))
                start = None
        if start is not None:
            runs.append((start, xs[-1]))
        rows.append((ys[j], ys[j + 1], tuple(runs)))
    rects, j = [], 0
    while j < len(rows):  # merge consecutive bands with the same runs
        k = j
        while k + 1 < len(rows) and rows[k + 1][2] == rows[j][2]:
            k += 1
        rects += [(a, b, rows[j][0], rows[k][1]) for a, b in rows[j][2]]
        j = k + 1
    return rects


def plate_with_holes(outer, holes, z0, z1, rgba, runs_along: str = "x") -> list[Box]:
    """Boxes of a plate from z0 to z1 with rectangular through-holes (body frame).

    runs_along: the axis along which kept cells merge into long boxes; the seams between boxes then run
    across the other axis from every hole corner.
    """
    if runs_along not in ("x", "y"):
        raise ValueError(f"runs_along must be 'x' or 'y', got {runs_along!r}")
    if runs_along == "x":
        return [box_between((a, c, z0), (b, d, z1), rgba) for a, b, c, d in rect_minus_holes(outer, holes)]
    swap = lambda r: (r[2], r[3], r[0], r[1])  # noqa: E731
    return [box_between((a, c, z0), (b, d, z1), rgba)
            for c, d, a, b in rect_minus_holes(swap(outer), [swap(h) for h in holes])]


def centred_rect(cx, cy, wx, wy):
    return (cx - wx / 2, cx + wx / 2, cy - wy / 2, cy + wy / 2)


# --- pose math -----------------------------------------------------------------------------------------

def yaw_quat(yaw: float) -> tuple:
    return tuple(p.getQuaternionFromEuler((0.0, 0.0, yaw)))


def rot(quat) -> np.ndarray:
    return np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)


def to_local(points, pos, quat) -> np.ndarray:
    """World points (N, 3) expressed in the frame (pos, quat)."""
    return (np.atleast_2d(points) - np.asarray(pos)) @ rot(quat)


def to_world(points, pos, quat) -> np.ndarray:
    return np.atleast_2d(points) @ rot(quat).T + np.asarray(pos)


def angle_deg(u, v) -> float:
    u, v = np.asarray(u, float), np.asarray(v, float)
    c = np.dot(u, v) / (np.linalg.norm(u) * np.linalg.norm(v))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def box_corners(box: Box) -> np.ndarray:
    """The 8 corners of a box in its body frame."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    return np.asarray(box.pos) + signs * np.asarray(box.half)


def pose(client: int, body: int):
    pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=client)
    return np.asarray(pos), quat


def penetration(client: int, a: int, b: int) -> float:
    """Deepest current interpenetration between bodies a and b (m, >= 0)."""
    pts = p.getContactPoints(bodyA=a, bodyB=b, physicsClientId=client)
    return max([0.0] + [-c[8] for c in pts])


def touching(client: int, a: int, b: int) -> bool:
    return len(p.getContactPoints(bodyA=a, bodyB=b, physicsClientId=client)) > 0


# --- configurations ------------------------------------------------------------------------------------

def check_variation(task: str, variation: str | None, allowed: tuple[str, ...]) -> None:
    if variation is not None and variation not in allowed:
        raise ValueError(f"unknown variation {variation!r} for task {task!r}; allowed: {', '.join(allowed)} "
                         f"(or none for in-domain)")


def grasp_pose_in_tcp(offset_x: float, offset_z: float, angle: float):
    """Pose in the TCP frame of a held object whose frame has z up (pins/edge pointing down the fingers).

    TCP: +z along the fingers (down), fingers close along y. The object's frame origin is its nominal pinch
    point; the grasp moves it along the pad (TCP x, z) and turns it a little about the pad normal (TCP y),
    the only in-hand rotation a flat pinch allows (angle in degrees).
    """
    flip = p.getQuaternionFromEuler((np.pi, 0.0, 0.0))  # object z up = -TCP z
    about_normal = p.getQuaternionFromEuler((0.0, np.radians(angle), 0.0))
    _, quat = p.multiplyTransforms((0, 0, 0), about_normal, (0, 0, 0), flip)
    return (float(offset_x), 0.0, float(offset_z)), tuple(quat)
