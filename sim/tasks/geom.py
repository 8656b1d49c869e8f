"""Shared pieces of the tasks: compound-box bodies, holes as gaps between boxes, pose math, contact depth.

Why boxes: PyBullet's concave triangle meshes block holes below ~0.7 mm clearance and convex meshes carry a
~0.85 mm collision margin (REFERENCE section 4), so every hole and slot here is the gap left between boxes,
and every collision feature is >= 2 mm thick (thinner ones are pushed through walls by the solver).

Why a box's bottom may be rounded: a square-edged pin dragged across the seam between two abutting fixture
boxes stalls there. Resting 0.03 mm deep in box A, it enters box B less deep sideways than downwards, and the
box-box test, which separates along the axis of least overlap, pushes it back out of B, every step (3 of 6
drags across the plug strip stalled). A bottom whose ends curve up meets the seam's edge on a slope of a few
degrees instead; that pin's end is a convex hull, so it and the fixture it meets get a thin margin.

A chamfered hole (the plug's slots, the usb ports) is the same gap between boxes, grown at the top, with four
sloped convex blocks (Hexa) around it that narrow it back to its size: convex hulls too, so that fixture gets the
thin margin as well.
"""
from __future__ import annotations

import os
import tempfile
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
    round_x: float = 0.0  # > 0: the bottom face curves up over its last round_x (m) at both x-ends
    round_y: float = 0.0  # the same at both y-ends (a box rounds along one axis only)

    @property
    def rounded(self) -> bool:
        return self.round_x > 0 or self.round_y > 0

    @property
    def hull(self) -> bool:  # has a convex-hull piece, which needs THIN_MARGIN
        return self.rounded


@dataclass(frozen=True)
class Hexa:
    """A convex six-faced block: a bottom quad and the quad over it (body frame, m; both counter-clockwise seen
    from above, top corner i over bottom corner i, each quad planar). A chamfer's sloped walls are these."""
    bottom: tuple
    top: tuple
    rgba: tuple[float, float, float, float] = GREY
    collide: bool = True
    visual: bool = True
    hull = True


MAX_SHAPES = 16  # PyBullet silently drops the children of a shape array beyond 16
ROUND_RADIUS = 8 * MM  # curvature of a rounded end: 1.5 mm of it rises 0.14 mm; a seam meets it at ~6 deg
ROUND_END = 1.5 * MM  # how much of a pin's end is ground round (plug blades along y, the usb shell along x)
HULL_HEIGHT = 1 * MM  # the rounded bottom is a convex hull this tall under the rest of the box
THIN_MARGIN = 1e-5  # m; PyBullet's default (~1 mm) rounds every box edge a hull meets and fattens the hull


def end_profile(half: float, length: float, segments: int = 8) -> list[tuple[float, float]]:
    """(u, z) outline of a bottom rounded over `length` at both ends of its axis u, from its -u top corner;
    z = 0 is the bottom."""
    flat = half - length
    if length <= 0 or flat < 0 or length ** 2 / (2 * ROUND_RADIUS) >= HULL_HEIGHT:
        raise ValueError(f"round_x/round_y must be in (0, {half}] m with a rise below {HULL_HEIGHT} m, got {length}")
    us = flat + length * np.linspace(0.0, 1.0, segments + 1)
    right = [(float(u), float((u - flat) ** 2 / (2 * ROUND_RADIUS))) for u in us]
    left = [(-u, z) for u, z in reversed(right)]
    return [(-half, HULL_HEIGHT)] + left + right + [(half, HULL_HEIGHT)]


def _obj_file(verts, faces) -> str:
    """A Wavefront file of a mesh (PyBullet reads convex and visual meshes only from files); faces count from 1."""
    fd, path = tempfile.mkstemp(suffix=".obj", prefix="visk_hull_")
    with os.fdopen(fd, "w") as f:
        f.writelines(f"v {x:.9g} {y:.9g} {z:.9g}\n" for x, y, z in verts)
        f.writelines("f " + " ".join(map(str, face)) + "\n" for face in faces)
    return path


def _hull_file(outline, axis: int, half_across: float) -> str:
    """The outline (along `axis`, 0 x or 1 y) extruded across the other horizontal axis."""
    n = len(outline)
    place = (lambda u, v, z: (u, v, z)) if axis == 0 else (lambda u, v, z: (v, u, z))
    verts = [place(u, s * half_across, z) for s in (-1, 1) for u, z in outline]
    faces = [list(range(n, 0, -1)), list(range(n + 1, 2 * n + 1))]
    faces += [[i + 1, (i + 1) % n + 1, (i + 1) % n + 1 + n, i + 1 + n] for i in range(n)]
    return _obj_file(verts, faces)


def _hexa_file(h: Hexa) -> str:
    faces = [[4, 3, 2, 1], [5, 6, 7, 8]] + [[i + 1, (i + 1) % 4 + 1, (i + 1) % 4 + 5, i + 5] for i in range(4)]
    return _obj_file(list(h.bottom) + list(h.top), faces)


def _collision_pieces(b: Box | Hexa) -> list[tuple]:
    """(shape type, half extents, position, mesh file) of a box: itself, or a box over a rounded hull; of a
    Hexa: its mesh."""
    if isinstance(b, Hexa):
        return [(p.GEOM_MESH, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), _hexa_file(b))]
    if not b.rounded:
        return [(p.GEOM_BOX, b.half, b.pos, "")]
    if b.round_x > 0 and b.round_y > 0:
        raise ValueError("a box's bottom is rounded along x or along y, not both")
    axis, length = (0, b.round_x) if b.round_x > 0 else (1, b.round_y)
    hx, hy, hz = b.half
    x, y, z = b.pos
    upper = (p.GEOM_BOX, (hx, hy, hz - HULL_HEIGHT / 2), (x, y, z + HULL_HEIGHT / 2), "")
    hull = _hull_file(end_profile(b.half[axis], length), axis, b.half[1 - axis])
    return [upper, (p.GEOM_MESH, (0.0, 0.0, 0.0), (x, y, z - hz), hull)]


def _thin_margin(client: int, shape: int) -> None:
    """Give every child of a collision shape THIN_MARGIN.

    changeDynamics sets it only on a body's base, so the shape is lent to a throwaway body's base first; the
    margin stays with the shape, which the real body's base or link then uses.
    """
    tmp = p.createMultiBody(0.0, shape, physicsClientId=client)
    p.changeDynamics(tmp, -1, collisionMargin=THIN_MARGIN, physicsClientId=client)
    p.removeBody(tmp, physicsClientId=client)


def _visual_piece(b) -> tuple:
    if isinstance(b, Hexa):
        return p.GEOM_MESH, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), _hexa_file(b)
    return p.GEOM_BOX, b.half, b.pos, ""


def _shape_arrays(client: int, boxes: list, sharp: bool) -> tuple[int, int, list]:
    col = [piece for b in boxes if b.collide for piece in _collision_pieces(b)]
    vis = [b for b in boxes if b.visual]
    vis_pieces = [_visual_piece(b) for b in vis]
    cid = vid = -1
    try:
        if len(col) > MAX_SHAPES:
            raise ValueError(f"a shape array takes at most {MAX_SHAPES} collision shapes, got {len(col)}")
        if col:
            types, halves, poss, files = zip(*col)
            cid = p.createCollisionShapeArray(list(types), halfExtents=list(halves), fileNames=list(files),
                                              meshScales=[(1, 1, 1)] * len(col), collisionFramePositions=list(poss),
                                              physicsClientId=client)
            if sharp:
                _thin_margin(client, cid)
        if vis:
            types, halves, poss, files = zip(*vis_pieces)
            vid = p.createVisualShapeArray(list(types), halfExtents=list(halves), fileNames=list(files),
                                           meshScales=[(1, 1, 1)] * len(vis), visualFramePositions=list(poss),
                                           physicsClientId=client)
    finally:
        for *_, path in col + vis_pieces:
            if path:
                os.unlink(path)
    return cid, vid, vis


def compound_body(client: int, boxes: list[Box | Hexa], pos, quat=(0, 0, 0, 1), mass: float = 0.0,
                  friction: float = 0.8, sharp: bool = False) -> int:
    """One rigid body made of boxes (and Hexa blocks).

    A shape array holds at most 16 boxes, so a static fixture with more is split into fixed, massless links
    (all at the base frame); a moving body must fit in one array, so that its mass and inertia are one base's.
    sharp: every shape gets THIN_MARGIN, as a body with rounded boxes always does and a fixture they touch must.
    (Box-box contacts ignore the margin, but a compound's margin moves its bounding box, so other bodies keep
    the default: their contacts, and their episodes, stay as they were.)
    """
    groups = [boxes[i:i + MAX_SHAPES] for i in range(0, len(boxes), MAX_SHAPES)]
    if mass > 0 and len(groups) > 1:
        raise ValueError(f"a moving body takes at most {MAX_SHAPES} boxes, got {len(boxes)}")
    sharp = sharp or any(b.hull for b in boxes)
    arrays = [_shape_arrays(client, g, sharp) for g in groups]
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


STALE_NORMAL_COS = float(np.cos(np.radians(3.0)))  # a kept contact normal this far off every fresh one is stale
FRESH_DISTANCE = 0.5 * MM  # how far apart a fresh query looks for the shapes' nearest points
# Bullet's filter of a static body (StaticFilter; its mask: everything but other static bodies), set on a fixture
# whose contacts are remade, so that switching its mask off and back on restores exactly what it was.
STATIC_GROUP, STATIC_MASK = 2, -1 ^ 2


def set_static_filter(client: int, body: int) -> None:
    for link in range(-1, p.getNumJoints(body, physicsClientId=client)):
        p.setCollisionFilterGroupMask(body, link, STATIC_GROUP, STATIC_MASK, physicsClientId=client)


def remake_stale_contacts(client: int, held: int, fixture: int) -> None:
    """Drop the held body's contacts with a fixture link whose normal a fresh query does not find; the next step
    remakes them.

    Bullet keeps a contact point, its normal included, while its two points stay close, however the bodies move
    meanwhile. A pin's end that met a plate seam's edge is then pushed back along that edge normal for as long
    as it is dragged on (every drag across a seam stalled), where a fresh query finds the curved end resting on
    the edge a few degrees off vertical. The fixture link's filter is switched off and on, not the pair's:
    that would drop every contact of the held body, the fingertips' too (PyBullet cleans the whole proxy).
    """
    kept = [c for c in p.getContactPoints(bodyA=held, bodyB=fixture, physicsClientId=client) if c[8] <= 0.0]
    if not kept:
        return
    found = {}
    for f in p.getClosestPoints(held, fixture, FRESH_DISTANCE, physicsClientId=client):
        found.setdefault(f[4], []).append(f[7])
    for link in {c[4] for c in kept if not any(np.dot(n, c[7]) > STALE_NORMAL_COS for n in found.get(c[4], []))}:
        p.setCollisionFilterGroupMask(fixture, link, STATIC_GROUP, 0, physicsClientId=client)
        p.setCollisionFilterGroupMask(fixture, link, STATIC_GROUP, STATIC_MASK, physicsClientId=client)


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


# A lead-in's slope, drop per width. 45 deg: at 30 deg the plug strip's slope pushed a pressed blade too weakly
# even to follow, and the expert stalled in a slot's corner, pressed on two slopes (RESULTS.md, "A wide lead-in").
CHAMFER_SLOPE = float(np.tan(np.radians(45.0)))


def chamfer_walls(hole, width: float, drop: float, z0: float, z1: float, rgba) -> list[Hexa]:
    """The four walls of a hole's chamfer (a lead-in), mitred at the corners: at the top z1 the opening is `width`
    wider a side than the hole (x0, x1, y0, y1) and narrows to it `drop` lower; below that they are the hole's
    walls down to z0. The plate around them needs the hole grown by `width` (`grown`)."""
    x0, x1, y0, y1 = hole
    inner = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    outer = [(x - width if x == x0 else x + width, y - width if y == y0 else y + width) for x, y in inner]
    walls = []
    for k in range(4):
        plan = [inner[k], outer[k], outer[(k + 1) % 4], inner[(k + 1) % 4]]
        tops = (z1 - drop, z1, z1, z1 - drop)
        walls.append(Hexa(tuple((x, y, z0) for x, y in plan), tuple((x, y, z) for (x, y), z in zip(plan, tops)), rgba))
    return walls


def grown(hole, by: float) -> tuple[float, float, float, float]:
    x0, x1, y0, y1 = hole
    return x0 - by, x1 + by, y0 - by, y1 + by


def centred_rect(cx, cy, wx, wy):
    return (cx - wx / 2, cx + wx / 2, cy - wy / 2, cy + wy / 2)


def rect_centres(rects) -> np.ndarray:
    """(x0, x1, y0, y1) rectangles (holes, slots) -> their (n, 2) centres."""
    return np.array([[(r[0] + r[1]) / 2, (r[2] + r[3]) / 2] for r in rects])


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
