"""What plug, usb and card share: an object already in the hand, a fixture on a grid, a penetration-proof check.

A task subclass gives its grid, its fixed held-out list and `spawn(client, config, variation)`, which creates
the bodies and returns a scene: the pure, workcell-free part (`track()` after every physics step,
`status(tcp_pos)` after every control step) that tests and sim/tasks/tolerance.py drive directly.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from sim.tasks.base import Task
from sim.tasks.geom import MM, Box, angle_deg, box_corners, check_variation, compound_body, grasp_pose_in_tcp, \
    penetration, pose, rect_centres, remake_stale_contacts, rot, set_static_filter, to_local, to_world, touching, yaw_quat

DOWN_TCP = tuple(p.getQuaternionFromEuler((np.pi, 0.0, 0.0)))  # TCP z down, TCP x = world x
DROP_DISTANCE = 15 * MM  # pinch point this far from the TCP: the object has left the fingers
JAM_TILT_DEG = 15.0  # held object turned this far against the fixture: wedged, not recoverable by pushing


def start_quat(yaw: float) -> tuple:
    """TCP orientation pointing down, turned by yaw about world z."""
    return tuple(p.multiplyTransforms((0, 0, 0), yaw_quat(yaw), (0, 0, 0), DOWN_TCP)[1])


@dataclass
class InsertionScene:
    """A held object whose pins must sit in the fixture's holes (plug blades, USB shell).

    pins: collision boxes of the held object (its frame); holes: (x0, x1, y0, y1) in the fixture frame, one
    per pin, open from z = top down. Success needs every pin tip corner at least `depth` below the top AND
    inside its hole (+ tol) AND the object upright within `tilt_max` AND, over the whole episode, no contact
    deeper than `pen_max`: a pin forced into a hole through a wall shows up as deep penetration first.
    """
    client: int
    fixture: int
    held: int
    grasp: tuple  # (pos, quat) of the held object in the TCP frame
    opening: float  # finger gap (m) that just clears the held object
    pins: list[Box]
    holes: list[tuple]
    top: float
    depth: float
    tol: float = 0.1 * MM  # only contact softness: a 0.1 mm rim overlap pressed in at 80 N showed 0.14-0.19 mm
    tilt_max: float = 4.0  # a 16 mm blade in a 0.5 mm-a-side slot cannot tilt more than 3.6 deg
    pen_max: float = 0.5 * MM
    max_pen: float = 0.0
    # Rounded pins slide over plate seams only if the contacts their ends made with a seam's edge are remade.
    # Square ones are left alone: made afresh at a seam, a box-box contact is the side face's again (the
    # axis of least overlap); remade before every control step (by the pair filter, which also dropped the
    # fingertips' contacts) they stalled in 4 of 5 drags across the strip, against 3 of 5 left alone.
    remake_stale: bool = False

    def track(self) -> None:
        """After every physics step: the episode's deepest penetration, and stale seam contacts remade."""
        self.max_pen = max(self.max_pen, penetration(self.client, self.held, self.fixture))
        if self.remake_stale:
            remake_stale_contacts(self.client, self.held, self.fixture)

    def measure(self) -> dict:
        """Depth of the shallowest pin tip, worst lateral excess over a hole edge, the pin tips' mean offset from
        their holes' centres in the fixture plane (x, y), tilt, episode penetration, whether it touches the
        fixture."""
        hp, hq = pose(self.client, self.held)
        fp, fq = pose(self.client, self.fixture)
        depth, outside, tip_centres = np.inf, -np.inf, []
        for pin, (x0, x1, y0, y1) in zip(self.pins, self.holes):
            c = box_corners(pin)
            tips = to_local(to_world(c[c[:, 2] <= c[:, 2].min() + 1e-9], hp, hq), fp, fq)
            depth = min(depth, float(self.top - tips[:, 2].max()))
            outside = max(outside, float(np.max([x0 - tips[:, 0], tips[:, 0] - x1, y0 - tips[:, 1],
                                                 tips[:, 1] - y1])))
            tip_centres.append(tips[:, :2].mean(0))
        tilt = angle_deg(rot(hq)[:, 2], rot(fq)[:, 2])
        offset = np.mean(np.array(tip_centres) - rect_centres(self.holes), axis=0)
        return {"depth": depth, "outside": outside, "offset": offset, "tilt": tilt, "max_pen": self.max_pen,
                "touch": touching(self.client, self.held, self.fixture)}

    def status(self, tcp_pos=None) -> tuple[bool, str | None]:
        m = self.measure()
        if m["max_pen"] > self.pen_max:
            return False, f"forced: penetrated {m['max_pen'] / MM:.2f} mm > {self.pen_max / MM:.2f} mm"
        if tcp_pos is not None and dropped(self.client, self.held, tcp_pos):
            return False, "dropped"
        if m["tilt"] > JAM_TILT_DEG and m["touch"]:
            return False, f"jammed: tilted {m['tilt']:.1f} deg against the fixture"
        ok = m["depth"] >= self.depth and m["outside"] <= self.tol and m["tilt"] <= self.tilt_max
        return ok, None


def dropped(client: int, held: int, tcp_pos) -> bool:
    return float(np.linalg.norm(pose(client, held)[0] - np.asarray(tcp_pos))) > DROP_DISTANCE


class HeldObjectTask(Task):
    """Base of plug, usb and card: grid sampling, grasp variation, held-out list, build, status."""
    grid_x: tuple[float, float] = (0.0, 0.0)
    grid_y: tuple[float, float] = (0.0, 0.0)
    yaw_deg: tuple[float, float] = (0.0, 0.0)  # fixture yaw range
    start_pos: tuple[float, float, float] = (0.45, 0.0, 0.15)  # one fixed start: the fixture must be found
    start_yaw: float = 0.0  # TCP yaw at the start pose (rad)
    grip_force: float = 30.0  # N
    grasp_offset: float = 3 * MM  # uniform +- along the pad (TCP x and z)
    grasp_angle: float = 1.0  # uniform +- deg about the pad normal; more snaps flat on contact (REFERENCE 4)
    held_out: tuple = ()  # the 10 committed evaluation configurations: (x, y, yaw deg, off x mm, off z mm, deg)
    unseen_radius: float = 3 * MM  # recording never puts the fixture this close to a held-out pose...
    unseen_yaw: float = 2.0  # ...with a yaw this close (deg)

    def __init__(self):
        self.scene = None

    # --- configurations ---
    def sample_config(self, rng: np.random.Generator) -> dict:
        while True:
            cfg = {
                "fixture": {"x": float(rng.uniform(*self.grid_x)), "y": float(rng.uniform(*self.grid_y)),
                            "yaw_deg": float(rng.uniform(*self.yaw_deg))},
                "grasp": {"offset_x": float(rng.uniform(-1, 1) * self.grasp_offset),
                          "offset_z": float(rng.uniform(-1, 1) * self.grasp_offset),
                          "angle_deg": float(rng.uniform(-1, 1) * self.grasp_angle)},
            }
            if not any(self._near(cfg, h) for h in self.held_out_configs()):
                return cfg

    def _near(self, a: dict, b: dict) -> bool:
        fa, fb = a["fixture"], b["fixture"]
        return (np.hypot(fa["x"] - fb["x"], fa["y"] - fb["y"]) < self.unseen_radius
                and abs(fa["yaw_deg"] - fb["yaw_deg"]) < self.unseen_yaw)

    def held_out_configs(self) -> list[dict]:
        return [{"fixture": {"x": x, "y": y, "yaw_deg": yaw},
                 "grasp": {"offset_x": ox * MM, "offset_z": oz * MM, "angle_deg": a}}
                for x, y, yaw, ox, oz, a in self.held_out]

    # --- the workcell-facing part ---
    def start_pose(self):
        return self.start_pos, start_quat(self.start_yaw)

    def spawn(self, client: int, config: dict, variation: str | None, tcp_pose=None):
        """Create fixture and held object (held at tcp_pose, default the start pose); return the scene."""
        raise NotImplementedError

    def check_variation(self, variation):
        check_variation(self.name, variation, self.variations)

    def build(self, world, config: dict, variation: str | None) -> None:
        self.check_variation(variation)
        tcp_pos, tcp_quat = self.start_pose()
        self.scene = self.spawn(world.client, config, variation, (tcp_pos, tcp_quat))
        world.reset_robot(tcp_pos, tcp_quat, self.scene.opening)
        world.grasp(self.scene.held, *self.scene.grasp, self.grip_force)
        # Whether the workcell passes itself to the callback or nothing, the scene tracks the same thing.
        world.add_step_callback(lambda *_: self.scene.track())

    def status(self, world) -> tuple[bool, str | None]:
        return self.scene.status(world.tcp_pose()[0])


def place_held(client: int, boxes, grasp_cfg: dict, tcp_pose, mass: float, friction: float):
    """Spawn a held object where the grasp puts it relative to the TCP; return (body, (pos_in_tcp, quat_in_tcp))."""
    pos_in_tcp, quat_in_tcp = grasp_pose_in_tcp(grasp_cfg["offset_x"], grasp_cfg["offset_z"], grasp_cfg["angle_deg"])
    pos, quat = p.multiplyTransforms(tcp_pose[0], tcp_pose[1], pos_in_tcp, quat_in_tcp)
    body = compound_body(client, boxes, pos, quat, mass=mass, friction=friction)
    return body, (pos_in_tcp, quat_in_tcp)


def fixture_pose(config: dict):
    f = config["fixture"]
    return (f["x"], f["y"], 0.0), yaw_quat(np.radians(f["yaw_deg"]))


def spawn_insertion(client: int, config: dict, tcp_pose, fixture_boxes, held_boxes, pins, holes, top: float,
                    depth: float, opening: float, mass: float) -> InsertionScene:
    """Fixture at the configured pose, held object at the TCP, wrapped in an InsertionScene."""
    remake = any(pin.rounded for pin in pins)
    fixture = compound_body(client, fixture_boxes, *fixture_pose(config), friction=0.4, sharp=remake)
    held, grasp = place_held(client, held_boxes, config["grasp"], tcp_pose, mass, friction=1.0)
    if remake:
        set_static_filter(client, fixture)
    return InsertionScene(client, fixture, held, grasp, opening, pins, holes, top, depth, remake_stale=remake)
