"""Card swiping: a credit card, already grasped, swiped through the slot of a magnetic-stripe reader.

Reader frame: origin on the table under the read head, z up, the open-ended slot along y; yaw in (-30, 30) deg.
Card frame: origin at the pinch point (15 mm below the top edge), z up, long edge along x, pinched across its
thickness (y). The card's collision core is 3 mm thick (0.76 mm seen; thinner cores are pushed through the slot
walls, REFERENCE 4) in a 5 mm slot: 1 mm a side, and a yaw error of 1.3 deg already wedges a full-length card.
Success: while the card stays in the slot (deep enough, inside the walls, upright) its centre travels from one
side of the read head to the other, so the stripe passes the head.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.tasks.geom import CHAMFER_SLOPE, DARK, METAL, MM, Box, Hexa, angle_deg, box_between, box_corners, \
    compound_body, penetration, pose, rot, to_local, to_world, touching
from sim.tasks.held import JAM_TILT_DEG, HeldObjectTask, dropped, fixture_pose, place_held

CARD = (85.6 * MM, 54.0 * MM)  # length (x), height (z)
GRIP_BELOW_TOP = 15 * MM
SLOT_HALF = 2.5 * MM  # 5 mm slot
SLOT_HALF_LENGTH = 55 * MM
TOP, FLOOR = 40 * MM, 24 * MM  # reader top; slot floor (16 mm deep)
IN_SLOT_DEPTH = 6 * MM  # bottom edge at least this far below the top counts as in the slot
SWIPE = 25 * MM  # the card centre must pass from -SWIPE to +SWIPE (or back) along the slot in one stretch
# The wall tops slope into the slot along its length (a lead-in, as on the plug strip and the usb hub): a card
# lowered a few degrees off the slot's line lands on the slopes, not on a flat wall top, and the slopes' push
# on its two ends turns it in the pinch, a moment the pad feels and vision does not see.
SLOT_CHAMFER = 4.5 * MM

# colour, collision thickness, seen thickness, embossed digits on the skin side, mass (kg).
# The masses are ~6x a real card's 5 g: pinched between 30 g fingertips and pressed on the slot floor at the
# arm's ~12 N, a 5 g card sinks 0.35-0.9 mm into the floor (the solver's mass ratio), 15 g 0.12-0.2 mm,
# 25 g 0.07-0.12 mm, 50 g 0.04 mm (measured at 960 Hz); 30 g stays well inside the 0.5 mm penetration bound.
CARDS = {
    None: dict(rgba=(0.1, 0.25, 0.6, 1.0), core=3.0 * MM, seen=0.76 * MM, embossed=False, mass=0.030),
    "color": dict(rgba=(0.75, 0.12, 0.12, 1.0), core=3.0 * MM, seen=0.76 * MM, embossed=False, mass=0.030),
    "embossed": dict(rgba=(0.72, 0.72, 0.75, 1.0), core=3.0 * MM, seen=0.76 * MM, embossed=True, mass=0.032),
    "thin": dict(rgba=(0.95, 0.8, 0.1, 1.0), core=2.0 * MM, seen=0.25 * MM, embossed=False, mass=0.025),
}


def card_boxes(variation):
    """(all boxes, collision core) of a card variation."""
    spec = CARDS[variation]
    centre = (0.0, 0.0, GRIP_BELOW_TOP - CARD[1] / 2)
    core = Box((CARD[0] / 2, spec["core"] / 2, CARD[1] / 2), centre, visual=False)
    boxes = [core, Box((CARD[0] / 2, spec["seen"] / 2, CARD[1] / 2), centre, spec["rgba"], collide=False)]
    if spec["embossed"]:  # four groups of raised digits, 0.5 mm proud, on the face the skin finger pinches
        y = -spec["core"] / 2
        boxes += [box_between((x0 * MM, y - 0.5 * MM, -6 * MM), ((x0 + 15) * MM, y, -2 * MM), METAL)
                  for x0 in (-36, -18, 0, 18)]
    return boxes, core


def reader_boxes() -> list[Box | Hexa]:
    w, L, c = 20 * MM, SLOT_HALF_LENGTH, SLOT_CHAMFER
    slope_top = TOP - c * CHAMFER_SLOPE  # where each slope meets the slot's straight wall
    boxes = [box_between((-w, -L, 0.0), (-SLOT_HALF - c, L, TOP), DARK),
             box_between((SLOT_HALF + c, -L, 0.0), (w, L, TOP), DARK),
             box_between((-SLOT_HALF, -L, 0.0), (SLOT_HALF, L, FLOOR), DARK),
             # the read head, set flush into the wall at the slot's middle, below the slope: seen, not felt
             box_between((SLOT_HALF, -5 * MM, 28 * MM), (SLOT_HALF + 1 * MM, 5 * MM, 34 * MM), METAL, collide=False)]
    for inner, outer in ((SLOT_HALF, SLOT_HALF + c), (-SLOT_HALF, -SLOT_HALF - c)):
        plan = [(inner, -L), (outer, -L), (outer, L), (inner, L)]
        if inner < 0:  # keep the quads counter-clockwise seen from above
            plan = plan[::-1]
        tops = [slope_top if x == inner else TOP for x, _ in plan]
        boxes.append(Hexa(tuple((x, y, 0.0) for x, y in plan), tuple((x, y, z) for (x, y), z in zip(plan, tops)), DARK))
    return boxes


@dataclass
class SwipeScene:
    client: int
    fixture: int
    held: int
    grasp: tuple
    opening: float
    core: Box
    tol: float = 0.1 * MM
    tilt_max: float = 10.0  # card plane vs slot plane; a 3 mm card in 16 mm of 5 mm slot stays within ~7 deg
    pen_max: float = 0.5 * MM
    max_pen: float = 0.0
    run: tuple | None = None  # (min, max) of the card centre along the slot in the current in-slot stretch
    swiped: bool = False

    def measure(self) -> dict:
        cp, cq = pose(self.client, self.held)
        rp, rq = pose(self.client, self.fixture)
        c = box_corners(self.core)
        bottom = to_local(to_world(c[c[:, 2] <= c[:, 2].min() + 1e-9], cp, cq), rp, rq)
        within = bottom[np.abs(bottom[:, 1]) <= SLOT_HALF_LENGTH]  # corners beyond an open end are free
        tilt = angle_deg(rot(cq)[:, 1], rot(rq)[:, 0])
        return {"depth": float(TOP - bottom[:, 2].max()),
                "outside": float(np.abs(within[:, 0]).max() - SLOT_HALF) if len(within) else np.inf,
                "tilt": min(tilt, 180.0 - tilt),
                "along": float(to_local(cp, rp, rq)[0, 1]),
                "max_pen": self.max_pen}

    def in_slot(self, m: dict) -> bool:
        return m["depth"] >= IN_SLOT_DEPTH and m["outside"] <= self.tol and m["tilt"] <= self.tilt_max

    def track(self) -> None:
        self.max_pen = max(self.max_pen, penetration(self.client, self.held, self.fixture))
        m = self.measure()
        if not self.in_slot(m):
            self.run = None
            return
        lo, hi = self.run or (m["along"], m["along"])
        self.run = (min(lo, m["along"]), max(hi, m["along"]))
        self.swiped |= self.run[0] <= -SWIPE and self.run[1] >= SWIPE

    def status(self, tcp_pos=None) -> tuple[bool, str | None]:
        if self.max_pen > self.pen_max:
            return False, f"forced: penetrated {self.max_pen / MM:.2f} mm > {self.pen_max / MM:.2f} mm"
        if tcp_pos is not None and dropped(self.client, self.held, tcp_pos):
            return False, "dropped"
        tilt = self.measure()["tilt"]
        if tilt > JAM_TILT_DEG and touching(self.client, self.held, self.fixture):
            return False, f"jammed: tilted {tilt:.1f} deg against the reader"
        return self.swiped, None


class CardTask(HeldObjectTask):
    name = "card"
    variations = ("color", "embossed", "thin")
    max_steps = 300
    grid_x = (0.40, 0.55)  # 15 cm
    grid_y = (-0.20, 0.20)  # 40 cm
    yaw_deg = (-30.0, 30.0)
    start_pos = (0.475, 0.0, 0.17)
    start_yaw = np.pi / 2  # card's long edge along world y: along the slot of a reader at yaw 0
    grip_force = 20.0
    held_out = (
        (0.4445, -0.1532, -7.5, -2.4, 1.5, -0.1),
        (0.4540, -0.0966, -7.7, 0.1, 2.8, -0.3),
        (0.4589, -0.0164, -13.2, -0.1, 0.9, 0.1),
        (0.4455, 0.0645, 10.3, 1.2, 1.4, -0.6),
        (0.4530, 0.1604, -25.9, -2.3, -1.9, -0.5),
        (0.4907, -0.1804, -17.9, 1.7, 0.4, 0.1),
        (0.5254, -0.0541, 9.2, -0.1, -1.5, -0.2),
        (0.5274, 0.0263, -15.0, -2.0, -1.5, 0.7),
        (0.5162, 0.0642, 0.2, -0.5, 1.3, -0.4),
        (0.5055, 0.1787, 18.0, -1.1, -1.2, -0.6),
    )

    def spawn(self, client, config, variation, tcp_pose=None):
        self.check_variation(variation)
        boxes, core = card_boxes(variation)
        reader = compound_body(client, reader_boxes(), *fixture_pose(config), friction=0.4)
        card, grasp = place_held(client, boxes, config["grasp"], tcp_pose or self.start_pose(),
                                 CARDS[variation]["mass"], friction=1.0)
        return SwipeScene(client, reader, card, grasp, CARDS[variation]["core"] + 10 * MM, core)
