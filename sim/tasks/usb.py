"""USB insertion: a USB-A stick, already grasped, into a specific port (the one by the green LED) of a hub.

Hub frame: origin on the table under the target port's centre; four ports in a row along y, 20 mm apart,
openings facing up. Stick frame: origin at the pinch point (body centre), z up, connector pointing down,
its 12 mm width along x, pinched across its thickness (y). The connector is a solid 12 x 4.5 x 12 mm shell in
collision (thick enough not to be pushed through walls); ports clear it by 0.5 mm a side, like the plug.

Every port has a lead-in, for the plug strip's reason (sim/tasks/plug.py): on a flat face nothing felt says which
way the port is; on a slope the push toward it loads the pads differently for each direction. 4.5 mm a side at
the plug's 45 deg, the reach a vision estimate leaves the plug's blades; 5.5 mm of face stays between neighbours.
"""
from __future__ import annotations

from sim.tasks.geom import BLACK, CHAMFER_SLOPE, DARK, METAL, MM, ROUND_END, Box, box_between, centred_rect, \
    chamfer_walls, grown, plate_with_holes
from sim.tasks.held import HeldObjectTask, spawn_insertion

CLEARANCE = 0.5 * MM
SHELL = (12.0 * MM, 4.5 * MM, 12.0 * MM)  # width (x), thickness (y), length (z)
PORT_Y = (40 * MM, 20 * MM, 0.0, -20 * MM)  # the target is the third from the +y end
TOP, DEPTH = 24 * MM, 14 * MM
PORT_CHAMFER = 4.5 * MM
SEATED = 10 * MM  # shell tip this deep counts as inserted (12 mm shell, body face within 2 mm of the hub)
BLUE = (0.1, 0.3, 0.8, 1.0)
ORANGE = (0.95, 0.45, 0.05, 1.0)
GREEN = (0.1, 0.9, 0.2, 1.0)

# body boxes per variation; `cable` is a cable's moulded plug with the cable itself seen, not felt
STICKS = {
    None: [Box((9 * MM, 4 * MM, 20 * MM), rgba=BLUE)],
    "cable": [Box((8 * MM, 4 * MM, 12 * MM), rgba=BLACK),
              box_between((-2 * MM, -2 * MM, 12 * MM), (2 * MM, 2 * MM, 30 * MM), BLACK, collide=False),
              box_between((2 * MM, -2 * MM, 26 * MM), (90 * MM, 2 * MM, 30 * MM), BLACK, collide=False)],
    "stick2": [Box((11 * MM, 5 * MM, 28 * MM), rgba=ORANGE)],
}
# kg. Heavier than a real stick (10 g) for the solver: pinched between the arm's heavy fingers and pressed on a
# lead-in's slope, a 10 g shell sank 0.52 mm into it (forced, by the check), 20 g 0.23 mm, 50 g (the plug's) 0.08.
MASS = {None: 0.050, "cable": 0.060, "stick2": 0.060}


def port_hole(y: float) -> tuple:
    return centred_rect(0.0, y, SHELL[0] + 2 * CLEARANCE, SHELL[1] + 2 * CLEARANCE)


def hub_boxes() -> list[Box]:
    """The hub: a floor and a plate with the four ports.

    The plate's boxes run along y (two full-length side rails, short pieces between ports): merged along x,
    the seams at y = +-2.75 mm beside the target port gave the dragged shell ghost contacts with sideways
    normals that Bullet deepens past 0.5 mm (5 of 50 episodes forced); along y no seam meets the port's
    long walls, and the plate is 8 boxes instead of 13.
    """
    outer = (-20 * MM, 20 * MM, -32 * MM, 52 * MM)
    floor = box_between((outer[0], outer[2], 0.0), (outer[1], outer[3], TOP - DEPTH), BLACK)
    led = box_between((11 * MM, -2 * MM, TOP), (15 * MM, 2 * MM, TOP + 0.5 * MM), GREEN, collide=False)
    lead = box_between((-3 * MM, 52 * MM, 2 * MM), (3 * MM, 120 * MM, 8 * MM), BLACK, collide=False)
    holes = [port_hole(y) for y in PORT_Y]
    plate = plate_with_holes(outer, [grown(h, PORT_CHAMFER) for h in holes], TOP - DEPTH, TOP, DARK, runs_along="y")
    return [floor, led, lead] + plate + [wall for h in holes for wall in chamfer_walls(
        h, PORT_CHAMFER, PORT_CHAMFER * CHAMFER_SLOPE, TOP - DEPTH, TOP, DARK)]


def stick_boxes(variation):
    body = STICKS[variation]
    bottom = min(b.pos[2] - b.half[2] for b in body if b.collide)
    # its x-ends ground round: square, they caught on the hub plate's seams at x = +-6.5 mm (sim/tasks/geom.py)
    shell = Box((SHELL[0] / 2, SHELL[1] / 2, SHELL[2] / 2), (0.0, 0.0, bottom - SHELL[2] / 2), METAL,
                round_x=ROUND_END)
    return body + [shell], [shell]


class UsbTask(HeldObjectTask):
    name = "usb"
    variations = ("cable", "stick2")
    max_steps = 450  # 45 s: a careful search for an 8 mm (3 sigma) estimate error needs ~35 s after the approach
    grid_x = (0.375, 0.525)  # 15 cm
    grid_y = (-0.10, 0.10)  # 20 cm
    start_pos = (0.45, 0.0, 0.16)
    grip_force = 25.0
    lead_in = PORT_CHAMFER  # the slope a pressed shell off its port meets, this far out (plus the clearance)
    held_out = (
        (0.4145, -0.0726, 0.0, 2.3, -0.5, 0.6),
        (0.4336, -0.0513, 0.0, -0.3, -0.4, 0.5),
        (0.4144, -0.0004, 0.0, 0.1, -1.2, 0.4),
        (0.3869, 0.0538, 0.0, -0.7, -2.8, -0.6),
        (0.4058, 0.0669, 0.0, -2.4, 0.2, 0.8),
        (0.5020, -0.0839, 0.0, -1.7, 0.7, 0.2),
        (0.4669, -0.0403, 0.0, 2.7, -1.3, 0.2),
        (0.4613, -0.0115, 0.0, 2.1, -0.5, -1.0),
        (0.5017, 0.0383, 0.0, 3.0, -1.4, -0.6),
        (0.5054, 0.0923, 0.0, 0.0, 1.6, -0.2),
    )

    def spawn(self, client, config, variation, tcp_pose=None):
        self.check_variation(variation)
        boxes, pins = stick_boxes(variation)
        thickness = 2 * STICKS[variation][0].half[1]
        return spawn_insertion(client, config, tcp_pose or self.start_pose(), hub_boxes(), boxes, pins,
                               [port_hole(0.0)], TOP, SEATED, opening=thickness + 10 * MM, mass=MASS[variation])
