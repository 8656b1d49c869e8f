"""The book expert: press the red book's top, pivot it towards the robot, grasp the tilted book, pull it out.

A teleoperator sees the red book's spine and its top to a few millimetres. They bring the closed hand over
the top just behind the spine, lower it slowly until they feel it land (the arm's lag), then press down with
a controlled force (by lag: the impedance arm presses with stiffness x lead) and drag towards themselves:
friction at the fingertips pivots the book about its bottom front edge. The squeezed row (sim/tasks/book.py)
holds the book at the tilt it was left at, so they open, reach the open fingers round the part of the book
that now stands in front of its neighbours, close, lift its bottom edge over the lip and pull it out.
If the fingers close on nothing (the book fell back upright when they let go of its top), they rise, press
and drag again, further this time. They see which neighbours stand taller than the red book, so they hover
above those and press a little to the side away from a taller one. Where they feel the landing tells them
where the red top is: felt off to a side where the neighbour is taller (under one finger, or anywhere when
both neighbours are taller, the red top being the lowest), the hand is on that neighbour's edge; felt off to
a side where the neighbour is lower, the red top is there. They rise and land again away from or towards it,
halving the step when they overshoot, and reach for the book where the landings put it.

Measured (held-out configs): a press below ~5 N, or with the hard finger plates, slides over the top without
tilting it; dragged at 3 cm/s the controller's damping ate the lead and the press, and the tips slipped.
touch=False: the same estimate; it lowers to the estimated top and drags along it at the estimated depth
(open loop: a top seen too high is never pressed, and the tilting top drops away from a fixed-height drag).
"""
from __future__ import annotations

import numpy as np

from sim.experts.common import Expert, commanded_pose, perturb_direction, step_toward
from sim.experts.feel import lag, press_offset_y
from sim.tasks.book import BOOK_FRONT, HEIGHT, THICK
from sim.tasks.geom import MM, pose
from sim.world import STIFFNESS_POS

FINGER_BOTTOM = 10 * MM  # the finger bottoms below the TCP (the tips' lower edge, sim/robot.py)
PRESS_AT = 8 * MM  # press the top this far behind the spine
# Press this far to the side of a taller neighbour: the closed fingers are ~3 mm narrower than the book, so a
# y error of a millimetre or two towards a taller neighbour puts a fingertip on its edge, and the press then
# slides off that edge without tilting the red book (most of the failures on 50 random shelves). A shorter
# neighbour is harmless: the fingers still land on the red book's top.
AWAY_FROM_TALLER = 4 * MM
# Landed on a taller neighbour's edge: rise, move this far away from it and land again, the step halved each
# time it reverses (between two taller neighbours the closed fingers have ~1.5 mm a side), at most STEPS_ASIDE
# landings again. On random shelf 32 two 3 mm steps bounced between the two taller neighbours.
STEP_ASIDE, STEPS_ASIDE = 3 * MM, 3
# Where the press is felt, off the TCP (flat on both fingers: < 2.5 mm; one finger on a step: ~10.5 mm; the
# hand half over a lower neighbour: about half the overhang).
FLAT, ONE_FINGER = 3.5 * MM, 7 * MM
HOVER = 15 * MM  # approach height over the estimated top, or over a taller neighbour's
TOUCH_LAG = 0.6 * MM  # blocked this far behind a downward command: landed on the top
PRESS = 10.0  # N: below ~5 N the plates slide over the top without tilting the book
DRAG_SPEED = 0.02  # m/s towards the robot while pressing
# Drag the top this far in front of the spine: ~27 deg of tilt, which the neighbours hold. At 75 mm (~22 deg)
# and 85 mm (~23 deg) held-out book 2 fell back upright when the fingers let go of its top.
DRAG = 95 * MM
OPEN_LIFT = 5 * MM  # rise while opening, so the fingers leave the top cleanly
# Where the open fingers close on a tilted book: in front of the neighbours (whose spines are at the rack
# front) and below the tilted top, for any tilt from ~12 to ~30 deg.
GRASP_X = -22 * MM  # TCP x from the estimated spine
GRASP_BELOW_TOP = 30 * MM  # TCP z below the estimated (upright) top
REACH_SPEED = 0.03  # m/s: the open fingers straddle the book with ~10 mm a side
CLOSED_ON = 1.0 * MM  # opening above the book's thickness at which the fingers have closed on it
LIFT = 15 * MM  # first lift the book's bottom edge over the lip, then pull it out
PULL = np.array([-0.22, 0.0, 0.05])  # m: out of the rack and up
EMPTY = 5 * MM  # closed this far narrower than the book: the fingers hold nothing
# Each retry drags this much further: a steeper tilt the neighbours hold better (~34 deg topples). At 5 mm the
# tilt at release barely grew (~30 deg each time) and shelves 7, 13 and 27 fell back upright on every retry.
REDRAG = 15 * MM
RETRIES = 2


def land_again_by(offset: float, taller: dict, step: float, last_move: int) -> tuple[float, float]:
    """From where a landing is felt (offset: press centre minus TCP y, m), how far along y to move and land
    again (0: press here), and the step aside to keep. taller: {-1: -y neighbour taller, +1: +y one}."""
    side = int(np.sign(offset))
    if abs(offset) < FLAT:
        return 0.0, step
    if not taller[side]:  # the red top's edge, the rest of the hand over a lower neighbour
        return 2 * offset, step
    if abs(offset) >= ONE_FINGER or taller[-side]:  # on the taller neighbour's edge
        step = step / 2 if last_move == side else step  # overshot: the last move was towards this neighbour
        return -side * step, step
    return 0.0, step  # on the red top's edge or on the taller neighbour's: cannot tell, press here


class BookExpert(Expert):
    def reset(self, obs, info) -> None:
        """The one look: the red book's spine and top, to a few millimetres."""
        scene = self.env.task.scene
        self.rng = np.random.default_rng(self.seed)
        book_pos = np.asarray(pose(self.world.client, scene.books[scene.target])[0])
        seen = book_pos + self.rng.normal(0, self.params.perception_mm * MM, 3)
        self.height = HEIGHT[scene.target] * MM
        self.thick = THICK[scene.target] * MM
        self.top = seen[2] + self.height / 2
        self.spine = BOOK_FRONT + (seen[0] - book_pos[0])  # x of the spine (the rack front is known by eye too)
        self.press_x = self.spine + PRESS_AT
        self.y = seen[1]
        left, right = self._neighbour_heights(scene)
        self.taller = {-1: left > self.height, +1: right > self.height}  # by side: -y, +y
        # Pressed towards +y when only the -y neighbour is taller, the other way when only the +y one is.
        self.press_y = self.y + AWAY_FROM_TALLER * (int(self.taller[-1]) - int(self.taller[+1]))
        self.above = HOVER + max(0.0, left - self.height, right - self.height)  # hover clear of both neighbours
        self.phase, self.grip = "approach", 1.0
        self.drag, self.retries, self.asides = DRAG, 0, 0
        self.step, self.felt_y = STEP_ASIDE, 0.0  # the next step aside; the y the landings moved the press by
        self.last_move = 0  # direction of the last move (-1, 0, +1)
        self.mark = None  # TCP where the current phase began

    def _neighbour_heights(self, scene) -> list[float]:
        """Heights (m) of the books left (-y) and right of the red one, 0 at a row end (the ends are lower).

        A 5-25 mm step between touching books is plain to see, unlike a position to a millimetre.
        """
        ys = {b: pose(self.world.client, body)[0][1] for b, body in scene.books.items()}
        row = sorted(ys, key=ys.get)
        i = row.index(scene.target)
        return [HEIGHT[row[j]] * MM if 0 <= j < len(row) else 0.0 for j in (i - 1, i + 1)]

    def act(self, obs) -> np.ndarray:
        prm, w = self.params, self.world
        tcp = w.tcp_pose()[0]
        target, _ = commanded_pose(w)
        press = None
        hover = np.array([self.press_x, self.press_y, self.top + FINGER_BOTTOM + self.above])
        if self.phase == "approach":
            goal, speed = hover, prm.approach_speed
            if np.linalg.norm(tcp - hover) < 1 * MM:
                self.phase = "descend"
        if self.phase == "descend":
            goal, speed = np.array([self.press_x, self.press_y, self.top + FINGER_BOTTOM - 10 * MM]), prm.contact_speed
            landed = -lag(w)[2] > TOUCH_LAG if self.touch else tcp[2] < self.top + FINGER_BOTTOM
            move = 0.0
            if landed and self.touch and self.asides < STEPS_ASIDE:
                move, self.step = land_again_by(press_offset_y(w), self.taller, self.step, self.last_move)
            if move:
                self.phase, self.asides = "retreat", self.asides + 1
                self.press_y, self.felt_y = self.press_y + move, self.felt_y + move
                self.last_move = int(np.sign(move))
            elif landed:
                self.phase = "pivot"
        if self.phase == "pivot":
            goal, speed, press = np.array([self.spine - self.drag, self.press_y, tcp[2]]), DRAG_SPEED, PRESS
            if not self.touch:  # open loop: along the estimated top, as deep as it believes it presses
                goal[2], press = self.top + FINGER_BOTTOM - PRESS / STIFFNESS_POS, None
            if tcp[0] < self.spine - self.drag + 1 * MM:
                self.phase, self.mark = "open", tcp.copy()
        if self.phase == "open":
            self.grip, goal, speed = 0.0, self.mark + [0, 0, OPEN_LIFT], prm.contact_speed
            if w.opening() > self.thick + 12 * MM:
                self.phase = "reach"
        if self.phase == "reach":
            goal = np.array([self.spine + GRASP_X, self.y + self.felt_y, self.top - GRASP_BELOW_TOP])
            speed = REACH_SPEED
            if np.linalg.norm(tcp - goal) < 1 * MM:
                self.phase = "grasp"
        if self.phase == "grasp":
            self.grip, goal, speed = 1.0, tcp, prm.contact_speed
            if w.opening() < self.thick + CLOSED_ON:
                self.phase, self.mark = "lift", tcp.copy()
        if self.phase in ("lift", "pull") and w.opening() < self.thick - EMPTY and self.retries < RETRIES:
            self.phase, self.retries, self.drag = "retreat", self.retries + 1, self.drag + REDRAG  # holds nothing
        if self.phase == "retreat":  # straight up in front of the spines, then over the top again
            goal, speed = np.array([*tcp[:2], hover[2]]), REACH_SPEED
            if tcp[2] > hover[2] - 1 * MM:
                self.phase = "approach"
        if self.phase == "lift":
            goal, speed = self.mark + [0, 0, LIFT], REACH_SPEED
            if tcp[2] > self.mark[2] + LIFT - 1 * MM:
                self.phase, self.mark = "pull", tcp.copy()
        if self.phase == "pull":
            goal, speed = self.mark + PULL, prm.approach_speed

        delta = perturb_direction(step_toward(target, goal, speed), self.rng, prm.perturb_deg)
        if press is not None:  # force by lag: the impedance arm presses with stiffness x lead
            delta[2] = (tcp[2] - press / STIFFNESS_POS) - target[2]
        action = np.zeros(7)
        action[:3], action[6] = delta, self.grip
        return action

