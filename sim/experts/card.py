"""The card-swiping expert: approach the reader, touch down, find the slot by feel, touch its floor, swipe.

The slot leaves 1 mm a side and the reader's pose is seen to a few millimetres and its yaw to a few degrees, so
the card edge usually lands on the slopes into the slot or on a wall top first. With touch, the expert lowers only the card's last ~18 mm over the
slot's open end (yaw-tolerant), feels the landing (pad shear, the arm's lag), slides sideways along the wall
top under a light press until the edge drops in, touches the slot floor, and swipes through the read head a
little above the floor: it gives way sideways when a wall pushes back and turns the hand against the yaw
moment the walls put on the card (felt as the pad's centre of pressure moving along the card).
Without touch it descends to the estimated depth and swipes along the estimate.
"""
from __future__ import annotations

import numpy as np

from sim.experts.common import Expert, perturb_direction, step_toward
from sim.experts.feel import lag, read_pad, tcp_yaw, wrap
from sim.tasks.card import CARD, FLOOR, GRIP_BELOW_TOP, SLOT_CHAMFER, SWIPE, TOP
from sim.tasks.geom import CHAMFER_SLOPE, MM

EDGE = CARD[1] - GRIP_BELOW_TOP  # the card's bottom edge below the TCP (nominal grasp)
HOVER = 15 * MM  # approach height of the edge over the estimated reader top
SLOW_FROM = 6 * MM  # slow down this far above the estimated top
# Card centre along the slot where the swipe starts and ends. At the start only the card's last ~18 mm hang over
# the slot's open end, so the edge drops in even 2-3 deg off in yaw; the walls then align it as it slides in.
START, END = -80 * MM, SWIPE + 20 * MM
TOUCH_SHEAR = 1.0  # N of pad shear change that means the card touched something
TOUCH_LAG = 0.6 * MM  # the arm held back this far from its target: blocked
# Lead of the target below the TCP while sliding on the wall top (~4 N at 8000 N/m). Its friction on the reader
# (0.4 x 4 N) stays under the 2.4 N that a CAUGHT lag pulls with; at 6 N (0.8 mm) plain sliding read as a catch
# and the sweep stalled on the wall top (seeds 27, 30).
PRESS = 0.5 * MM
DROPPED = 0.7 * MM  # below the touch height: the edge is inside the slot
SWEEP = (8 * MM, -8 * MM)  # sideways offsets visited in turn: over 3 sigma of the perception error
CAUGHT = 0.3 * MM  # sideways lag while sweeping: the edge is caught (pulling on would wedge it by friction)
SWEEP_SPEED = 0.003  # m/s along the wall top: a 2 deg yaw error leaves ~1.3 mm of free width, passed in 0.4 s
STALL = 5  # control steps blocked without sinking: resting on the floor
# Snags at the slot's mouth: felt within ~1 mm of the touch height on flat wall tops; a card turned against
# the slopes wedges where they meet the slot, their drop lower (it read as the floor, and the swipe ran too high).
SNAG_DEPTH = SLOT_CHAMFER * CHAMFER_SLOPE + 2 * MM
FLOOR_CLEARANCE = 2.5 * MM  # swipe this far above the felt floor
SWIPE_SPEED = 0.02  # m/s
YIELD = 0.1 * MM  # sideways lag tolerated before the expert gives way to a wall
# A card turned against the walls presses them at its two ends: a yaw moment that moves the pad's centre of
# pressure along the card (measured: -5 mm at +1.2 deg, -9.9 mm, the pad's edge, once the card turns in the
# pinch). The expert turns the hand to take the moment away: a turn per mm of shift, outside a dead band.
YAW_GAIN = np.radians(0.05)  # rad per control step per mm of shift
YAW_DEAD = 1.0  # mm
YAW_MAX = np.radians(0.3)  # rad per control step
# The hand turns by a share of the yaw still to turn each step, not at full rate until done: the turn then
# lasts most of the approach, so the demos show a hand turning by what is left wherever it is. Turned at full
# rate in the first few steps and never again, they taught no correction late in the approach (the policies
# reached the reader with 61-82 % of the start's yaw error left, 9-10 deg where the slot takes 2-3; they still
# do with this turn: RESULTS.md, first section).
TURN_GAIN = 0.1  # of the remaining yaw error per control step
TURN_STEP = 0.03  # rad per control step (0.3 rad/s)
TURNED = np.radians(0.2)  # yaw error at which the approach counts as turned
# A person sees a reader's yaw to a few degrees, not to the 1 deg the experts share: at 1 deg the demos seldom
# showed the walls turning a card, and the policies reach the reader a median 9-10 deg off (RESULTS.md).
SEEN_YAW_DEG = 4.0


class CardExpert(Expert):
    def __init__(self, env, seed: int = 0, touch: bool = True, **params):
        super().__init__(env, seed, touch, **{"perception_yaw_deg": SEEN_YAW_DEG, **params})
        self.rng = np.random.default_rng(seed)
        self.phase = "idle"

    # --- episode setup --------------------------------------------------------------------------
    def reset(self, obs, info) -> None:
        """Draw this episode's perception error (once) and plan the swipe in the estimated reader frame."""
        f, prm = info["config"]["fixture"], self.params
        self.centre = np.array([f["x"], f["y"], 0.0]) + self.rng.normal(0.0, prm.perception_mm * MM, 3)
        self._set_yaw(np.radians(f["yaw_deg"]) + np.radians(self.rng.normal(0.0, prm.perception_yaw_deg)))
        self.edge_top = self.centre[2] + TOP + EDGE  # TCP height where the edge meets the estimated top
        self.phase = "approach"
        self.base = None  # pad baseline, taken when the approach ends (it removes the locked-in shear)
        self.sweep_i, self.offset, self.stalled = 0, 0.0, 0
        self.z_touch = self.z_swipe = None
        self.plan = None  # without touch: where the operator believes the hand is (open loop)

    def _set_yaw(self, yaw: float) -> None:
        self.yaw = yaw
        self.axis = np.array([-np.sin(yaw), np.cos(yaw), 0.0])  # along the slot (the reader's y)
        self.side = np.array([np.cos(yaw), np.sin(yaw), 0.0])  # across the slot

    def point(self, along: float, z: float) -> np.ndarray:
        """A TCP position: `along` the estimated slot (card centre), at the current sideways offset, height z."""
        p = self.centre + self.axis * along + self.side * self.offset
        return np.array([p[0], p[1], z])

    # --- the control step -----------------------------------------------------------------------
    def act(self, obs) -> np.ndarray:
        w = self.env.world
        tcp = w.tcp_pose()[0]
        target = w._target_pos
        move, turn = np.zeros(3), 0.0
        if self.plan is None or self.touch:
            self.plan = tcp.copy()
        here = self.plan
        base = target if self.touch else self.plan  # where the next step starts from
        if self.phase == "approach":
            move = self._toward(target, self.point(START, self.edge_top + HOVER), self.params.approach_speed)
            turn = self._turn(w)
            if np.linalg.norm(tcp - self.point(START, self.edge_top + HOVER)) < 1 * MM and abs(turn) < TURNED:
                self.base = read_pad(w.pad_contacts())
                self.phase = "descend"
        elif self.phase == "descend":
            move, turn = self._descend(w, here, base), self._turn(w)
        elif self.phase == "search":
            move = self._search(w, tcp, target)
        elif self.phase == "insert":  # a card wedged between the slopes turns the hand too
            move, turn = self._insert(w, tcp, target), self._align(w)
        elif self.phase in ("swipe", "return"):
            move, turn = self._swipe(w, here, base), self._align(w)
        self.plan = self.plan + move
        action = np.zeros(7)
        action[:3], action[5], action[6] = move, turn, 1.0
        return action

    # --- phases -----------------------------------------------------------------------------------
    def _toward(self, current, goal, speed) -> np.ndarray:
        """One step toward goal with the paper's direction noise (corrected next step, as the goal stays)."""
        return perturb_direction(step_toward(current, goal, speed), self.rng, self.params.perturb_deg)

    def _turn(self, w) -> float:
        return float(np.clip(TURN_GAIN * wrap(self.yaw + np.pi / 2 - tcp_yaw(w)), -TURN_STEP, TURN_STEP))

    def _touched(self, w) -> bool:
        if not self.touch:
            return False
        shear = np.linalg.norm(read_pad(w.pad_contacts()).shear - self.base.shear)
        return shear > TOUCH_SHEAR or -lag(w)[2] > TOUCH_LAG

    def _descend(self, w, tcp, target) -> np.ndarray:
        """Down over the swipe start, slowing near the estimated top, until the card touches something."""
        if not self.touch:  # straight to the estimated depth, then along the estimate
            depth = self.edge_top - (TOP - FLOOR - FLOOR_CLEARANCE)
            goal = self.point(START, depth)
            if np.linalg.norm(tcp - goal) < 0.5 * MM:
                self.phase = "swipe"
            return self._toward(target, goal, self.params.contact_speed)
        if self._touched(w):
            self.z_touch = tcp[2]
            in_slot = tcp[2] < self.edge_top - (TOP - FLOOR) / 2  # went in: a snag or the floor, not a wall top
            self.phase = "insert" if in_slot else "search"
            return np.zeros(3)
        fast = tcp[2] > self.edge_top + SLOW_FROM
        speed = self.params.approach_speed if fast else self.params.contact_speed
        return self._toward(target, self.point(START, self.edge_top - 40 * MM), speed)

    def _search(self, w, tcp, target) -> np.ndarray:
        """Slide sideways along the wall top, pressing lightly, until the edge drops into the slot."""
        if tcp[2] < self.z_touch - DROPPED:
            self.offset = float((tcp - self.centre) @ self.side)  # stay where it fell in
            self.phase = "insert"
            return np.zeros(3)
        if self.sweep_i >= len(SWEEP):  # no slot within reach: give up
            self.phase = "done"
            return np.zeros(3)
        goal_offset = SWEEP[self.sweep_i]
        now = float((target - self.centre) @ self.side)
        step = float(np.clip(goal_offset - now, -SWEEP_SPEED / 10, SWEEP_SPEED / 10))
        if abs(goal_offset - now) < 0.05 * MM:
            self.sweep_i += 1
        move = self._toward(np.zeros(3), self.side * step, SWEEP_SPEED)
        sideways = float(lag(w) @ self.side)
        if abs(sideways) > CAUGHT:  # the edge has caught in the slot's mouth: stop pulling, let it drop in
            move = -self.side * sideways
        move[2] = (tcp[2] - PRESS) - target[2]  # hold a light press on the wall top
        return move

    def _insert(self, w, tcp, target) -> np.ndarray:
        """Down into the slot until the edge rests on its floor; a snag at the mouth sends it back to the sweep.

        Blocked half a slot depth below the touch, or resting STALL steps low enough to be the floor (below
        the estimated top by half the slot depth, or clearly below a touch that was itself in the slot), it
        is the floor; resting higher, the edge has caught on the mouth.
        """
        blocked = -lag(w)[2] > TOUCH_LAG
        self.stalled = self.stalled + 1 if blocked else 0
        half = (TOP - FLOOR) / 2
        low = tcp[2] < self.edge_top - half or tcp[2] < self.z_touch - SNAG_DEPTH
        if (blocked and tcp[2] < self.z_touch - half) or (self.stalled >= STALL and low):
            self.z_swipe = tcp[2] + FLOOR_CLEARANCE
            self.phase = "swipe"
            return np.zeros(3)
        if self.stalled >= STALL:
            self.z_touch, self.stalled, self.phase = tcp[2], 0, "search"
            return np.zeros(3)
        goal = tcp.copy()
        goal[2] = self.z_touch - (TOP - FLOOR) - 3 * MM
        move = self._toward(target, goal, self.params.contact_speed)
        move[:2] = 0.0  # the walls hold it sideways
        return move

    def _align(self, w) -> float:
        """Turn the hand against the yaw moment the walls put on the card (touch only)."""
        if not self.touch:
            return 0.0
        shift = read_pad(w.pad_contacts()).cop_x - self.base.cop_x
        if abs(shift) < YAW_DEAD:
            return 0.0
        turn = float(np.clip(YAW_GAIN * (shift - np.sign(shift) * YAW_DEAD), -YAW_MAX, YAW_MAX))
        self._set_yaw(self.yaw + turn)
        return turn

    def _swipe(self, w, tcp, target) -> np.ndarray:
        """Along the slot at the swipe height; give way sideways when a wall pushes back; then back again."""
        z = self.z_swipe if self.z_swipe is not None else target[2]
        end = END if self.phase == "swipe" else START
        if self.touch and abs(float(lag(w) @ self.side)) > YIELD:  # a wall pushes back: follow it
            self.offset = float((tcp - self.centre) @ self.side)
        move = self._toward(target, self.point(end, z), SWIPE_SPEED)
        if abs(float((tcp - self.point(end, z)) @ self.axis)) < 1 * MM:
            self.phase = "return" if self.phase == "swipe" else "done"
        return move
