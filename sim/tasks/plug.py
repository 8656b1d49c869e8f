"""Plug insertion: a two-blade (NEMA 1-15) plug, already grasped, into the first socket of a power strip.

Strip frame: origin on the table under the first socket's blade-pair centre; sockets run along -y, each with
two blade slots (separated along x) and a ground hole 12 mm towards -y, as on a NEMA 5-15 strip.
Plug frame: origin at the pinch point (body centre), z up, blades pointing down, blade pair along x,
pinched across y. Blades are 2 mm thick in collision (1.5 mm seen): thinner ones are pushed through walls.
Clearance 0.5 mm a side: the feasibility study (REFERENCE 4) found 18/20 with touch and 0/20 without.

Why the holes are chamfered, as a real receptacle's are: on a flat face a blade 1 mm off its slot feels the same
as one 5 mm off, so nothing felt says which way to go and a policy can only learn the demos' average search, a
slow drift (RESULTS.md, "Why the learned plug search stalls"). On a chamfer a blade off its slot rests on a slope
that pushes it toward the slot: the push loads the pads differently for each direction (the skin reads it), moves
the hand a little against the arm's stiffness (a person feels that give and follows it), and is too weak to slide
the blade in against a hold (a straight push 0.6-3 mm off stays on the slope). The blade slots' lead-ins reach
5 mm off, as far as a vision estimate leaves the blades (RESULTS.md, "A wide lead-in"): 2 mm a side at 30 deg
(commit 94552f0) reached 2.5 mm, where most policies never arrived. They are 45 deg: at 30 deg the push was too
weak even to follow, and the expert stalled in a slot's corner, pressed on two slopes (46/50, median 90 steps).
"""
from __future__ import annotations

from sim.tasks.geom import BLACK, CHAMFER_SLOPE, DARK, METAL, MM, RED, ROUND_END, WHITE, Box, box_between, \
    centred_rect, chamfer_walls, grown, plate_with_holes
from sim.tasks.held import HeldObjectTask, spawn_insertion

CLEARANCE = 0.5 * MM  # per side
BLADE = (2.0 * MM, 6.35 * MM, 16.0 * MM)  # collision thickness (x), width (y), length (z)
BLADE_SEEN = 1.5 * MM
BLADE_PITCH = 12.7 * MM  # centre to centre, along x
GROUND = (4.0 * MM, 19.0 * MM)  # square side, length (longer than the blades, as on real plugs)
GROUND_OFFSET = 12.0 * MM  # ground pin centre from the blade-pair centre, along -y
SOCKET_PITCH = 40 * MM
N_SOCKETS = 4
TOP, DEPTH = 38 * MM, 20 * MM  # strip height; socket depth (blades 16 mm, so the plug face seats on the top)
# Lead-ins: each hole's top is this much wider a side, narrowing to the hole down a 45 deg slope. The blade slots'
# are as wide as the ridges to their neighbours allow (0.7 mm left between the two slots' rims, 0.3 mm to the
# ground hole's); the ground hole keeps a narrow one.
BLADE_CHAMFER, GROUND_CHAMFER = 4.5 * MM, 1.0 * MM
CHAMFERS = (BLADE_CHAMFER, BLADE_CHAMFER, GROUND_CHAMFER)
SEATED = 14 * MM  # blade tips this deep count as inserted (plug face within 2 mm of the strip)

# body half extents (m), colour, blade-pair y offset from the pinch point, ground pin?
PLUGS = {
    None: dict(body=[Box((18 * MM, 10 * MM, 13 * MM), rgba=WHITE)], blade_y=0.0, ground=False),
    "ground-pin": dict(body=[Box((18 * MM, 13 * MM, 13 * MM), rgba=WHITE)], blade_y=4 * MM, ground=True),
    # a stepped plug: a wide face plate under a narrow grip
    "shape": dict(body=[box_between((-21 * MM, -11 * MM, -13 * MM), (21 * MM, 11 * MM, -7 * MM), WHITE),
                        box_between((-11 * MM, -7.5 * MM, -7 * MM), (11 * MM, 7.5 * MM, 15 * MM), WHITE)],
                  blade_y=0.0, ground=False),
    "size": dict(body=[Box((24 * MM, 14 * MM, 17 * MM), rgba=WHITE)], blade_y=0.0, ground=False),
    "color": dict(body=[Box((18 * MM, 10 * MM, 13 * MM), rgba=BLACK)], blade_y=0.0, ground=False),
}


def socket_holes(y: float) -> list[tuple]:
    """Blade slots (-x, +x) and ground hole of the socket whose blade pair is centred at (0, y); their lead-ins
    are CHAMFERS, in the same order."""
    wx, wy = BLADE[0] + 2 * CLEARANCE, BLADE[1] + 2 * CLEARANCE
    g = GROUND[0] + 2 * CLEARANCE
    return [centred_rect(-BLADE_PITCH / 2, y, wx, wy), centred_rect(BLADE_PITCH / 2, y, wx, wy),
            centred_rect(0.0, y - GROUND_OFFSET, g, g)]


def strip_boxes() -> list[Box]:
    holes = [(h, w) for k in range(N_SOCKETS) for h, w in zip(socket_holes(-k * SOCKET_PITCH), CHAMFERS)]
    outer = (-28 * MM, 28 * MM, -(N_SOCKETS - 1) * SOCKET_PITCH - 30 * MM, 45 * MM)
    floor = box_between((outer[0], outer[2], 0.0), (outer[1], outer[3], TOP - DEPTH), DARK)
    switch = box_between((-8 * MM, 24 * MM, TOP), (8 * MM, 38 * MM, TOP + 5 * MM), RED)  # marks the first socket
    plate = plate_with_holes(outer, [grown(h, w) for h, w in holes], TOP - DEPTH, TOP, WHITE)
    return [floor, switch] + plate + [wall for h, w in holes
                                      for wall in chamfer_walls(h, w, w * CHAMFER_SLOPE, TOP - DEPTH, TOP, WHITE)]


def plug_boxes(variation):
    """(all boxes, pins) of a plug variation; pins are the collision boxes the check follows."""
    spec = PLUGS[variation]
    bottom = min(b.pos[2] - b.half[2] for b in spec["body"])
    half = (BLADE[0] / 2, BLADE[1] / 2, BLADE[2] / 2)
    pins = [Box(half, (sx * BLADE_PITCH / 2, spec["blade_y"], bottom - half[2]), visual=False, round_y=ROUND_END)
            for sx in (-1, 1)]
    seen = [Box((BLADE_SEEN / 2, half[1], half[2]), b.pos, METAL, collide=False) for b in pins]
    if spec["ground"]:
        pins.append(Box((GROUND[0] / 2, GROUND[0] / 2, GROUND[1] / 2),
                        (0.0, spec["blade_y"] - GROUND_OFFSET, bottom - GROUND[1] / 2), METAL, round_y=ROUND_END))
    return spec["body"] + pins + seen, pins


class PlugTask(HeldObjectTask):
    name = "plug"
    variations = ("ground-pin", "shape", "size", "color")
    max_steps = 450  # 45 s: a careful search for an 8 mm (3 sigma) estimate error needs ~35 s after the approach
    grid_x = (0.415, 0.485)  # 7 cm
    grid_y = (-0.10, 0.10)  # 20 cm
    start_pos = (0.45, 0.0, 0.16)
    grip_force = 30.0
    lead_in = BLADE_CHAMFER  # the slope a pressed pin off its slot meets, this far out (plus the clearance)
    held_out = (
        (0.4268, -0.0838, 0.0, -2.9, -2.1, -0.3),
        (0.4294, -0.0428, 0.0, -1.5, 0.5, -0.5),
        (0.4205, -0.0084, 0.0, -3.0, 2.5, -0.2),
        (0.4395, 0.0285, 0.0, 2.1, 0.8, -0.7),
        (0.4225, 0.0898, 0.0, 1.9, 2.2, -0.6),
        (0.4677, -0.0802, 0.0, -0.9, 1.4, 0.1),
        (0.4595, -0.0470, 0.0, 0.0, -0.8, -0.4),
        (0.4783, 0.0034, 0.0, 0.3, -1.4, 0.7),
        (0.4560, 0.0312, 0.0, 0.6, 2.5, -0.5),
        (0.4720, 0.0702, 0.0, 1.1, 0.3, -0.5),
    )

    def spawn(self, client, config, variation, tcp_pose=None):
        self.check_variation(variation)
        boxes, pins = plug_boxes(variation)
        holes = socket_holes(0.0)[:len(pins)]  # the first socket; its ground hole only if the plug has a pin
        thickness = 2 * max(b.half[1] for b in PLUGS[variation]["body"])
        return spawn_insertion(client, config, tcp_pose or self.start_pose(), strip_boxes(), boxes, pins, holes,
                               TOP, SEATED, opening=thickness + 10 * MM, mass=0.05)
