"""What the card and book experts feel: the pad's contact forces against a baseline, the arm's lag, where along y
the hand feels a press, the TCP yaw.

A teleoperator knows their own command, so the lag of the actual TCP behind the controller's target is fair
feedback: the impedance arm presses with stiffness x lag (sim/world.py), so a blocked move shows as lag.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from sim.experts.common import commanded_pose


@dataclass(frozen=True)
class PadReading:
    normal: float  # N, summed over the left pad's contacts
    shear: np.ndarray  # (2,) N, summed friction force in pad x, y
    cop_x: float  # mm, centre of pressure along pad x (= -TCP x: along a card's long edge)


def read_pad(rows: np.ndarray) -> PadReading:
    """Summary of world.pad_contacts() rows [x_mm, y_mm, normal_N, shear_x_N, shear_y_N]."""
    if len(rows) == 0:
        return PadReading(0.0, np.zeros(2), 0.0)
    normal = float(rows[:, 2].sum())
    cop = float((rows[:, 0] * rows[:, 2]).sum() / normal) if normal > 1e-9 else 0.0
    return PadReading(normal, rows[:, 3:5].sum(0), cop)


def lag(world) -> np.ndarray:
    """Controller target minus actual TCP position (m): what a blocked or pressing move builds up."""
    return commanded_pose(world)[0] - world.tcp_pose()[0]


def press_offset_y(world) -> float:
    """Where along world y the hand feels a press, relative to the TCP (m; 0 with no contact).

    The force-weighted centre of the hand's contacts with anything but the arm: near 0 for a hand that landed
    flat on both fingers, about a finger's offset for one that landed on a step (one finger on a taller edge).
    """
    points = [c for c in p.getContactPoints(bodyA=world.body, physicsClientId=world.client) if c[2] != world.body]
    force = sum(c[9] for c in points)
    if force < 1e-6:
        return 0.0
    return sum(c[9] * c[5][1] for c in points) / force - world.tcp_pose()[0][1]


def tcp_yaw(world) -> float:
    """Heading of the TCP x axis in the world xy plane (rad)."""
    from sim.world import quat_to_matrix

    r = quat_to_matrix(world.tcp_pose()[1])
    return float(np.arctan2(r[1, 0], r[0, 0]))


def wrap(angle):
    """Angle(s) in rad wrapped to [-pi, pi); a float in, a float out, an array in, an array out."""
    return (angle + np.pi) % (2 * np.pi) - np.pi
