"""Physics evidence that alignment needs touch: how far off can a straight push still succeed?

    python -m sim.tasks.tolerance --task plug     (usb, card, book)

plug/usb/card: the held object hangs on the force-limited stand-in grip (no arm), exactly above its hole or
slot but for a lateral error along one fixture axis (card: across the slot, or a yaw error), and is pushed
straight down, carefully (12 N cap, command at most 1.5 mm ahead) and forcibly (30-80 N, command far ahead,
also dragged sideways towards the hole). Each row prints what the success check says, and why.
plug and usb also drag the pins along the fixture's face, across the seams between the plate's boxes.
book: a floating fingertip presses the red book's top edge with a set force and drags it towards the robot.
"""
from __future__ import annotations

import argparse

import numpy as np
import pybullet as p

from schema import PHYSICS_HZ
from sim.tasks.card import FLOOR, SLOT_CHAMFER, SWIPE, TOP as READER_TOP, CardTask, card_boxes
from sim.tasks.geom import MM, box_corners, rect_centres, rot, yaw_quat
from sim.tasks.held import start_quat
from sim.tasks.standin import FloatingGrip, physics, push, step

ZERO_GRASP = {"offset_x": 0.0, "offset_z": 0.0, "angle_deg": 0.0}
CAREFUL = dict(force=12.0, lead=1.5 * MM)
LEAD_IN = 5 * MM  # start with the tips this far above the surface


def centred_config(task) -> dict:
    return {"fixture": {"x": float(np.mean(task.grid_x)), "y": float(np.mean(task.grid_y)), "yaw_deg": 0.0},
            "grasp": dict(ZERO_GRASP)}


def insertion_start(task, client, config, variation, error_xy):
    """Spawn with the pins over their holes but for error_xy (fixture frame, m); return (scene, tcp_pos).

    With no grasp offset the held object's frame is world-aligned and sits at the TCP (yaw 0 tasks).
    """
    scene = task.spawn(client, config, variation, ((0, 0, 1), start_quat(0.0)))
    pins = np.array([box_corners(b) for b in scene.pins])  # (pins, 8, 3), object frame
    holes = rect_centres(scene.holes)
    f = config["fixture"]
    xy = np.array([f["x"], f["y"]]) + holes.mean(0) - pins[:, :, :2].mean((0, 1)) + np.asarray(error_xy)
    tcp = np.array([xy[0], xy[1], scene.top + LEAD_IN - pins[:, :, 2].min()])
    p.resetBasePositionAndOrientation(scene.held, tcp, (0, 0, 0, 1), physicsClientId=client)
    return scene, tcp


HARSH = dict(substeps=1, iterations=50)  # 240 Hz, 50 iterations: where REFERENCE 4 saw pins forced through walls


def insertion_trial(task, error_xy, force, lead, drag=0.0, variation=None, harsh=False) -> dict:
    """Push straight down to 18 mm past the surface (+ drag m towards the hole meanwhile); the check's verdict."""
    client, _ = physics(**(HARSH if harsh else {}))
    config = centred_config(task)
    scene, tcp = insertion_start(task, client, config, variation, error_xy)
    grip = FloatingGrip(client, scene.held, scene.grasp, tcp, start_quat(0.0), force)
    err = np.asarray(error_xy, float)
    toward = -err / np.linalg.norm(err) * drag if drag else np.zeros(2)
    travel = np.array([toward[0], toward[1], -(LEAD_IN + 18 * MM)])
    push(client, scene, grip, tcp, travel, float(np.linalg.norm(travel)), 0.01, force, lead)
    ok, why = scene.status(grip.tcp_pose()[0])
    out = {**scene.measure(), "ok": ok, "why": why}
    p.disconnect(client)
    return out


def seam_drag(task, start_xy, end_xy, variation=None) -> dict:
    """Press the pins on the fixture's face (12 N cap) at start_xy off their holes (fixture frame, m), then drag
    them in a straight line to end_xy at 10 mm/s, the command at most 1.5 mm ahead; where they got to.

    The face is many abutting boxes: a drag that stops on a seam between two of them is an artefact of the
    contact model, not a feature of the fixture.
    """
    client, _ = physics()
    scene, tcp = insertion_start(task, client, centred_config(task), variation, start_xy)
    grip = FloatingGrip(client, scene.held, scene.grasp, tcp, start_quat(0.0), CAREFUL["force"])
    push(client, scene, grip, tcp, (0, 0, -1), LEAD_IN + 1 * MM, 0.01, **CAREFUL)
    start = np.asarray(grip.tcp_pose()[0]) - [0.0, 0.0, CAREFUL["lead"]]  # keep pressing down while dragging
    move = np.r_[np.subtract(end_xy, start_xy), 0.0]
    push(client, scene, grip, start, move, float(np.linalg.norm(move)), 0.01, **CAREFUL)
    reached = np.asarray(grip.tcp_pose()[0][:2]) - tcp[:2] + start_xy
    out = {"reached": reached, "crossed": bool(np.linalg.norm(reached - end_xy) < 0.5 * MM),
           "max_pen": scene.max_pen}
    p.disconnect(client)
    return out


# Drags across each insertion fixture's seams (mm off the holes): the strip's run across y, between the slots
# too; the hub's along y at the ports' x edges, so its drags go along x between two ports.
SEAM_DRAGS = {"plug": [((x, y), (x, -y)) for x in (-20.0, 20.0) for y in (8.0, -8.0)],
              "usb": [((x, y), (-x, y)) for y in (-10.0, 10.0) for x in (-12.0, 12.0)]}


def force_in(scene, client, error_xy, force: float = 80.0, seconds: float = 0.5):
    """A constructed false insertion: teleport the held object to full depth, error_xy off its holes, so its pins
    sit inside the walls, and hold it there at `force` - what a naive depth check would call inserted."""
    pins = np.array([box_corners(b) for b in scene.pins])
    holes = rect_centres(scene.holes)
    fpos, fquat = p.getBasePositionAndOrientation(scene.fixture, physicsClientId=client)
    local = np.r_[holes.mean(0) - pins[:, :, :2].mean((0, 1)) + np.asarray(error_xy),
                  scene.top - scene.depth - 1 * MM - pins[:, :, 2].min(1).max()]  # shallowest tip
    pos = np.asarray(fpos) + rot(fquat) @ local
    p.resetBasePositionAndOrientation(scene.held, pos, fquat, physicsClientId=client)
    grip = FloatingGrip(client, scene.held, scene.grasp, pos, start_quat(0.0), force)
    step(client, scene, int(seconds * PHYSICS_HZ))
    return grip


def card_trial(error, yaw_deg, force, lead, variation=None) -> dict:
    """Lower the card into the slot 35 mm before the head, error across the slot and yaw_deg off, then swipe
    70 mm along it; the check's verdict (success needs the whole swipe in the slot)."""
    task = CardTask()
    client, _ = physics()
    config = centred_config(task)
    f = config["fixture"]
    rpos, rquat = np.array([f["x"], f["y"], 0.0]), yaw_quat(0.0)
    bottom = box_corners(card_boxes(variation)[1])[:, 2].min()
    tcp = rpos + rot(rquat) @ np.array([error, -(SWIPE + 10 * MM), READER_TOP + LEAD_IN - bottom])
    quat = start_quat(np.pi / 2 + np.radians(yaw_deg))
    scene = task.spawn(client, config, variation, (tcp, quat))
    grip = FloatingGrip(client, scene.held, scene.grasp, tcp, quat, force)
    step(client, scene, 10)
    depth = READER_TOP - FLOOR - 2 * MM  # down to 2 mm above the slot floor
    push(client, scene, grip, tcp, (0, 0, -1), LEAD_IN + depth, 0.01, force, lead)
    entered = scene.in_slot(scene.measure())
    start = np.asarray(grip.tcp_pose()[0])
    along = rot(rquat)[:, 1]
    push(client, scene, grip, start, along, 2 * (SWIPE + 10 * MM), 0.05, force, lead)
    ok, why = scene.status(grip.tcp_pose()[0])
    out = {**scene.measure(), "entered": entered, "ok": ok, "why": why}
    p.disconnect(client)
    return out


def fmt(m: dict) -> str:
    why = f"  {m['why']}" if m["why"] else ""
    return (f"{'SUCCESS' if m['ok'] else 'fail':7s} depth {m['depth'] / MM:6.2f} mm  outside {m['outside'] / MM:5.2f} mm"
            f"  tilt {m['tilt']:4.1f} deg  max pen {m['max_pen'] / MM:4.2f} mm{why}")


def insertion_report(task, variation=None) -> None:
    print(f"{task.name}: clearance 0.5 mm a side; pushed straight down, careful = 12 N cap, command <= 1.5 mm ahead")
    for axis, name in ((0, "x"), (1, "y")):
        for e in (0.0, 0.25, 0.45, 0.6, 0.8, 1.0, 1.5, 2.0, 3.0):
            xy = np.zeros(2)
            xy[axis] = e * MM
            print(f"  careful  {name} error {e:4.2f} mm: {fmt(insertion_trial(task, xy, **CAREFUL, variation=variation))}")
    print("forced: command far ahead (free-running), capped at F; 'drag' also pulls 2 mm sideways towards the hole;"
          " physics 960 Hz/100 iterations, or harsh 240 Hz/50 iterations")
    for harsh in (False, True):
        for e in (0.6, 1.0, 1.5):
            for force in (30.0, 80.0):
                for drag in (0.0, 2 * MM):
                    m = insertion_trial(task, (e * MM, 0.0), force, None, drag, variation, harsh)
                    print(f"  {'240' if harsh else '960'} Hz {force:3.0f} N {'drag' if drag else 'down'} x error"
                          f" {e:4.2f} mm: {fmt(m)}")


def seam_report(task, variation=None) -> None:
    print(f"{task.name}: pins pressed on the face (12 N cap) and dragged 16-24 mm across the plate's seams")
    for a, b in SEAM_DRAGS[task.name]:
        m = seam_drag(task, np.array(a) * MM, np.array(b) * MM, variation)
        x, y = m["reached"] / MM
        where = "crossed" if m["crossed"] else f"STOPPED at ({x:6.2f}, {y:6.2f}) mm"
        print(f"  ({a[0]:+5.1f}, {a[1]:+5.1f}) -> ({b[0]:+5.1f}, {b[1]:+5.1f}) mm: {where}"
              f"  max pen {m['max_pen'] / MM:4.2f} mm")


def card_report(variation=None) -> None:
    print(f"card: 3 mm core in a 5 mm slot (1 mm a side) under {SLOT_CHAMFER / MM:.1f} mm slopes; lowered then swiped"
          " 70 mm, careful = 12 N, <= 1.5 mm ahead")
    for e in (0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0):
        m = card_trial(e * MM, 0.0, **CAREFUL, variation=variation)
        print(f"  careful  across error {e:4.2f} mm: entered {m['entered']!s:5}  {fmt(m)}")
    for yaw in (0.5, 1.0, 1.5, 2.5, 4.0, -4.0, 8.0):
        m = card_trial(0.0, yaw, **CAREFUL, variation=variation)
        print(f"  careful  yaw error {yaw:4.1f} deg  : entered {m['entered']!s:5}  {fmt(m)}")
    for e in (3.0, 8.0):
        for force in (30.0, 80.0):
            m = card_trial(e * MM, 0.0, force, None, variation)
            print(f"  {force:3.0f} N forced across error {e:4.2f} mm: entered {m['entered']!s:5}  {fmt(m)}")


def press_finger(client: int, pos, friction: float = 1.6):
    """A fingertip pad (20 x 20 x 10 mm) on a vertical slider under a stiffly held carrier: the carrier sets x,y,
    the slider's motor presses down with a set force (newtons), like a force-controlled fingertip."""
    pad = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.01, 0.01, 0.005], physicsClientId=client)
    body = p.createMultiBody(1.0, -1, -1, pos, linkMasses=[0.05], linkCollisionShapeIndices=[pad],
                             linkVisualShapeIndices=[-1], linkPositions=[[0, 0, 0]], linkOrientations=[[0, 0, 0, 1]],
                             linkInertialFramePositions=[[0, 0, 0]], linkInertialFrameOrientations=[[0, 0, 0, 1]],
                             linkParentIndices=[0], linkJointTypes=[p.JOINT_PRISMATIC], linkJointAxis=[[0, 0, 1]],
                             physicsClientId=client)
    p.changeDynamics(body, 0, lateralFriction=friction, physicsClientId=client)
    cid = p.createConstraint(body, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0], pos, physicsClientId=client)
    p.changeConstraint(cid, maxForce=500, physicsClientId=client)
    return body, cid


def pivot_trial(press: float, drag: float, variation=None) -> dict:
    """Press the red book's top 12 mm behind its spine with `press` N, drag it `drag` m towards the robot at
    2 cm/s, lift the finger; tilts and how far the bottom front edge moved."""
    from sim.tasks.book import BOOK_FRONT, BookTask, tilt, world_corners
    task = BookTask()
    client, _ = physics()
    scene = task.spawn(client, task.held_out_configs()[0], variation)
    book = scene.books[0]
    top = world_corners(client, book)[:, 2].max()
    y = p.getBasePositionAndOrientation(book, physicsClientId=client)[0][1]
    start = np.array([BOOK_FRONT + 12 * MM, y, top + 15 * MM])
    finger, cid = press_finger(client, start)
    edge0 = world_corners(client, book)[[0, 2]]  # the two bottom front corners (x-, z-)
    p.setJointMotorControl2(finger, 0, p.VELOCITY_CONTROL, targetVelocity=-0.05, force=press, physicsClientId=client)
    step(client, scene, PHYSICS_HZ)
    peak, n = 0.0, int(drag / 0.02 * PHYSICS_HZ)
    for i in range(n):
        p.changeConstraint(cid, start - [drag * (i + 1) / n, 0, 0], maxForce=500, physicsClientId=client)
        step(client, scene)
        peak = max(peak, tilt(client, book))
    held_tilt = tilt(client, book)
    pivot_moved = float(np.linalg.norm(world_corners(client, book)[[0, 2]] - edge0, axis=1).max())
    p.setJointMotorControl2(finger, 0, p.VELOCITY_CONTROL, targetVelocity=0.2, force=50, physicsClientId=client)
    step(client, scene, int(1.5 * PHYSICS_HZ))
    out = {"peak": peak, "held": held_tilt, "after": tilt(client, book), "pivot_moved": pivot_moved,
           "status": scene.status()}
    p.disconnect(client)
    return out


def book_report(variation=None) -> None:
    print("book: fingertip (friction 1.6, x book 0.63) presses the red book's top edge, drags it towards the robot,"
          " lifts; tilts in deg")
    for drag in (0.06, 0.09, 0.12):
        for press in (0.1, 0.3, 1.0, 4.0, 16.0):
            m = pivot_trial(press, drag, variation)
            state = ("toppled" if m["after"] > 60 else "fell back" if m["after"] < 2 else "stays tilted")
            print(f"  drag {drag * 1e3:3.0f} mm press {press:4.1f} N: peak {m['peak']:5.1f}  at release {m['held']:5.1f}"
                  f"  1.5 s later {m['after']:5.1f} ({state})  bottom front edge moved {m['pivot_moved'] / MM:5.1f} mm"
                  f"  status {m['status']}")


def main(argv=None) -> None:
    from sim.tasks import TASKS
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", required=True, choices=list(TASKS))
    parser.add_argument("--variation", default=None)
    args = parser.parse_args(argv)
    task = TASKS[args.task]()
    if args.task == "card":
        card_report(args.variation)
    elif args.task == "book":
        book_report(args.variation)
    else:
        insertion_report(task, args.variation)
        seam_report(task, args.variation)


if __name__ == "__main__":
    main()
