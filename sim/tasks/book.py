"""Book retrieval: pull one book (the red one) out of a rack of eight, order shuffled every episode.

The rack stands at a fixed pose with the spines facing the robot (-x). A book comes out by pressing its top
edge and dragging it towards the robot: it pivots about its bottom front edge (a 4 mm lip stops it sliding),
then it is grasped across its thickness (world y) and pulled out. Too little press and the finger slips and the
book falls back; too much pull and it tips past its balance point and topples out.
The books stand touching, squeezed by a sliding bookend that a force-limited motor pushes with PRELOAD N
(as a real shelf's books squeeze each other): the neighbours' friction is what holds a tilted book where it
was left. Without it a tilted book has no resting angle: released it falls back below ~30-34 deg and
topples past ~34-36 deg, and no press-pivot-grasp sequence can work (measured). Touching books cost ~3x the
solver time of 1 mm gaps (REFERENCE 4).
Frictions are PyBullet's products of the two bodies' coefficients: book 0.63 gives book-book 0.4, the rack 0.16
gives book-floor 0.1 (at 0.5 the floor ate the bookend's squeeze before it reached the far end of the row);
a fingertip of friction f grips a book with 0.63 f.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from sim.tasks.base import Task
from sim.tasks.geom import MM, Box, angle_deg, box_between, box_corners, check_variation, compound_body, pose, \
    rot, to_world, touching
from sim.tasks.held import start_quat

TARGET = 0
N_BOOKS = 8
BOOK_DEPTH = 140 * MM
THICK = (24, 28, 18, 26, 30, 20, 25, 22, 27, 19, 23)  # mm, per book id (ids 8-10 only in '11-books')
HEIGHT = (205, 190, 225, 200, 180, 215, 195, 210, 185, 220, 200)  # mm
COLOURS = ((0.8, 0.1, 0.1), (0.1, 0.15, 0.45), (0.1, 0.4, 0.2), (0.85, 0.7, 0.2), (0.45, 0.3, 0.15),
           (0.1, 0.5, 0.55), (0.4, 0.2, 0.5), (0.5, 0.5, 0.5), (0.95, 0.5, 0.1), (0.45, 0.45, 0.1),
           (0.9, 0.6, 0.7))
BOOK_MASS, BOOK_FRICTION, RACK_FRICTION = 0.4, 0.63, 0.16
GAP = 1 * MM  # room left at the rack ends for the sliding bookend to take up
PRELOAD = 2.0  # N the sliding bookend squeezes the row with
RACK_FRONT, RACK_BACK, BASE = 0.43, 0.595, 12 * MM  # x of the rack's front and back edges; base board height
LIP = (8 * MM, 4 * MM)  # front lip depth, height
BOOK_FRONT = RACK_FRONT + LIP[0] + GAP
END = 10 * MM  # bookend thickness
RACK_WOOD = (0.6, 0.45, 0.3, 1.0)
OUT_MARGIN = 5 * MM  # every corner this far in front of the rack counts as out
LIFTED = 5 * MM  # lowest corner this high off the table: not resting on it
NEIGHBOUR_TOPPLED_DEG = 25.0
TOPPLED_DEG = 70.0

HELD_OUT_ORDERS = (
    (3, 6, 0, 1, 7, 4, 2, 5), (5, 2, 7, 4, 0, 6, 1, 3), (0, 4, 1, 6, 3, 5, 7, 2), (6, 1, 5, 3, 2, 7, 4, 0),
    (2, 7, 3, 5, 6, 0, 4, 1), (4, 0, 6, 2, 1, 3, 5, 7), (1, 5, 2, 0, 4, 7, 3, 6), (7, 3, 4, 6, 5, 1, 0, 2),
    (6, 4, 7, 0, 2, 1, 5, 3), (3, 1, 2, 7, 5, 6, 0, 4),
)
HELD_OUT_SEEDS = tuple(range(900_000, 900_010))  # seeds for the variations' removals/insertions


def books_for(config: dict, variation: str | None) -> list[int]:
    """The book ids on the shelf, left (-y) to right, for a configuration and variation."""
    order = list(config["order"])
    rng = np.random.default_rng(config["seed"])
    if variation == "5-books":  # the paper: same arrangements as the 10 evaluations, 3 random books removed
        drop = set(rng.choice([b for b in order if b != TARGET], size=3, replace=False).tolist())
        return [b for b in order if b not in drop]
    if variation == "11-books":  # the paper: order randomised
        return [int(b) for b in rng.permutation(len(THICK))]
    return order


def rack_length(n_books: int) -> float:
    """Inner length between the bookends: room for the thickest n books (at least the usual eight) + gaps."""
    n = max(n_books, N_BOOKS)
    return sum(sorted(THICK, reverse=True)[:n]) * MM + (n + 1) * GAP


def rack_boxes(length: float) -> list[Box]:
    h = length / 2 + END
    return [box_between((RACK_FRONT, -h, 0.0), (RACK_BACK, h, BASE), RACK_WOOD),
            box_between((RACK_FRONT, -h, BASE), (RACK_FRONT + LIP[0], h, BASE + LIP[1]), RACK_WOOD),
            box_between((RACK_BACK - 10 * MM, -h, BASE), (RACK_BACK, h, BASE + 80 * MM), RACK_WOOD),
            box_between((RACK_FRONT, -h, BASE), (RACK_BACK, -h + END, BASE + 140 * MM), RACK_WOOD),
            box_between((RACK_FRONT, h - END, BASE), (RACK_BACK, h, BASE + 140 * MM), RACK_WOOD)]


def book_boxes(book: int) -> list[Box]:
    """A book in its frame: origin at its centre, spine (front) towards -x; a pale band marks the spine."""
    half = (BOOK_DEPTH / 2, THICK[book] * MM / 2, HEIGHT[book] * MM / 2)
    band = Box((0.5 * MM, half[1] * 0.9, 8 * MM), (-half[0] - 0.5 * MM, 0.0, half[2] * 0.6), (0.95, 0.92, 0.8, 1.0),
               collide=False)
    return [Box(half, rgba=COLOURS[book] + (1.0,)), band]


@dataclass
class RackScene:
    client: int
    rack: int
    books: dict  # book id -> body
    target: int = TARGET
    neighbour_toppled: bool = False

    bookend: int = -1

    def track(self) -> None:
        self.neighbour_toppled |= any(tilt(self.client, b) > NEIGHBOUR_TOPPLED_DEG
                                      for k, b in self.books.items() if k != self.target)

    def status(self, tcp_pos=None) -> tuple[bool, str | None]:
        self.track()
        if self.neighbour_toppled:
            return False, "toppled: another book fell over"
        book = self.books[self.target]
        corners = world_corners(self.client, book)
        out = bool(np.all(corners[:, 0] < RACK_FRONT - OUT_MARGIN))
        on_table = corners[:, 2].min() < LIFTED
        if tilt(self.client, book) > TOPPLED_DEG and (on_table or touching(self.client, book, self.rack)):
            return False, "toppled: the target book fell over"
        if out and on_table:
            return False, "dropped"
        free = not touching(self.client, book, self.rack) and not any(
            touching(self.client, book, b) for k, b in self.books.items() if k != self.target)
        held = tcp_pos is None or float(np.linalg.norm(pose(self.client, book)[0] - np.asarray(tcp_pos))) < 0.15
        return out and free and held, None

    def progress(self) -> dict:
        """How far the target book has come, for rollouts that fail: its tilt (deg) and where its back is
        (mm in front of the rack's front edge: -149 standing, behind the lip, > OUT_MARGIN once out); and the
        same for the furthest of the other books, which tells a policy that went for the wrong book."""
        def out_mm(book):
            return (RACK_FRONT - world_corners(self.client, book)[:, 0].max()) / MM

        book, others = self.books[self.target], [b for k, b in self.books.items() if k != self.target]
        return {"tilt_deg": tilt(self.client, book), "out_mm": out_mm(book),
                "other_tilt_deg": max(tilt(self.client, b) for b in others), "other_out_mm": max(map(out_mm, others))}

    def hand_force(self) -> float:
        """N: the normal force on the target book from bodies that are not the shelf (the hand's fingers):
        the expert's press lands at ~12 N and eases as the book pivots; the squeeze of its neighbours is
        not counted."""
        shelf = {self.rack, self.bookend, *self.books.values()}
        return float(sum(c[9] for c in p.getContactPoints(bodyA=self.books[self.target], physicsClientId=self.client)
                         if c[2] not in shelf))


def world_corners(client: int, body: int) -> np.ndarray:
    pos, quat = pose(client, body)
    shape = p.getCollisionShapeData(body, -1, physicsClientId=client)[0]
    return to_world(box_corners(Box(tuple(np.asarray(shape[3]) / 2))), pos, quat)


def tilt(client: int, body: int) -> float:
    return angle_deg(rot(pose(client, body)[1])[:, 2], (0, 0, 1))


def shelf_ys(books: list[int]) -> tuple[list[float], float]:
    """Where the books stand, touching from the left bookend: each one's centre y, and the row's right end."""
    ys, y = [], -rack_length(len(books)) / 2
    for b in books:
        t = THICK[b] * MM
        ys.append(y + t / 2)
        y += t
    return ys, y


def target_spine_xy(config: dict) -> tuple[float, float]:
    """Where the red book's spine is on the table (m) in a configuration: what a policy must find."""
    books = books_for(config, None)
    return BOOK_FRONT, shelf_ys(books)[0][books.index(TARGET)]


def spawn_rack(client: int, books: list[int]) -> RackScene:
    length = rack_length(len(books))
    rack = compound_body(client, rack_boxes(length), (0.0, 0.0, 0.0), friction=RACK_FRICTION)
    ys, y_free = shelf_ys(books)
    bodies = {}
    for b, y in zip(books, ys):
        centre = (BOOK_FRONT + BOOK_DEPTH / 2, y, BASE + HEIGHT[b] * MM / 2 + 0.2 * MM)
        bodies[b] = compound_body(client, book_boxes(b), centre, mass=BOOK_MASS, friction=BOOK_FRICTION)
    return RackScene(client, rack, bodies, bookend=spawn_bookend(client, y_free, length))


def spawn_bookend(client: int, y_free: float, length: float) -> int:
    """A bookend plate on a prismatic joint along y, its face at y_free, pushed towards -y with PRELOAD N.

    It floats 1 mm over the rack floor so that the whole preload reaches the books (floor friction would
    eat ~2 N per sliding book, which is why the books start touching).
    """
    half = (BOOK_DEPTH / 2, END / 2, 60 * MM)
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=RACK_WOOD, physicsClientId=client)
    anchor = (BOOK_FRONT + BOOK_DEPTH / 2, length / 2 + END / 2, BASE + 1 * MM + half[2])
    body = p.createMultiBody(0, -1, -1, anchor, linkMasses=[0.2], linkCollisionShapeIndices=[col],
                             linkVisualShapeIndices=[vis], linkPositions=[[0, 0, 0]],
                             linkOrientations=[[0, 0, 0, 1]], linkInertialFramePositions=[[0, 0, 0]],
                             linkInertialFrameOrientations=[[0, 0, 0, 1]], linkParentIndices=[0],
                             linkJointTypes=[p.JOINT_PRISMATIC], linkJointAxis=[[0, 1, 0]], physicsClientId=client)
    start = y_free + half[1] - anchor[1]  # joint value with the plate's face on the last book
    p.resetJointState(body, 0, start, physicsClientId=client)
    p.changeDynamics(body, 0, lateralFriction=RACK_FRICTION, physicsClientId=client)
    p.setJointMotorControl2(body, 0, p.VELOCITY_CONTROL, targetVelocity=-0.05, force=PRELOAD, physicsClientId=client)
    return body


class BookTask(Task):
    name = "book"
    variations = ("5-books", "11-books")
    max_steps = 600  # the pull out against the neighbours' friction runs at ~8 mm/s
    start_pos = (0.38, 0.0, 0.32)
    opening = 0.045  # m: clears the thickest book

    def __init__(self):
        self.scene = None

    def sample_config(self, rng: np.random.Generator) -> dict:
        while True:  # evaluation orders are never recorded
            order = tuple(int(b) for b in rng.permutation(N_BOOKS))
            if order not in HELD_OUT_ORDERS:
                return {"order": list(order), "seed": int(rng.integers(2 ** 31))}

    def held_out_configs(self) -> list[dict]:
        return [{"order": list(o), "seed": s} for o, s in zip(HELD_OUT_ORDERS, HELD_OUT_SEEDS)]

    def spawn(self, client: int, config: dict, variation: str | None) -> RackScene:
        check_variation(self.name, variation, self.variations)
        return spawn_rack(client, books_for(config, variation))

    def start_pose(self):
        return self.start_pos, start_quat(0.0)

    def build(self, world, config: dict, variation: str | None) -> None:
        self.scene = self.spawn(world.client, config, variation)
        world.reset_robot(*self.start_pose(), self.opening)
        world.add_step_callback(lambda *_: self.scene.track())

    def status(self, world) -> tuple[bool, str | None]:
        return self.scene.status(world.tcp_pose()[0])
