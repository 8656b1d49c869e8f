"""What every scripted expert shares: a person's perception error, the paper's direction noise,
and a careful teleoperator's speed limits.

An expert stands in for the paper's VR teleoperator, not for an oracle: it sees the target only to
a few millimetres and must find the rest by touch.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schema import CONTROL_HZ


@dataclass(frozen=True)
class ExpertParams:
    perception_mm: float = 2.5  # std of the person's estimate of the target position, per axis (mm)
    perception_yaw_deg: float = 1.0  # std of the yaw estimate (deg; the card expert's own: SEEN_YAW_DEG)
    perturb_deg: float = 20.0  # the commanded velocity's direction is rotated by U(-a, a) (paper III-A)
    approach_speed: float = 0.05  # m/s in free space
    contact_speed: float = 0.01  # m/s near and in contact


def perturb_direction(velocity: np.ndarray, rng: np.random.Generator, max_deg: float) -> np.ndarray:
    """Rotate a 3-d velocity by a uniform angle in (-max_deg, max_deg) about a random axis normal to it.

    The speed is kept, only the direction changes: the operator then has to correct it, which is
    what makes the demonstrations contact-rich (paper, Data Collection).
    """
    v = np.asarray(velocity, float)
    speed = np.linalg.norm(v)
    if speed < 1e-12 or max_deg <= 0:
        return v.copy()
    u = v / speed
    axis = np.cross(u, rng.normal(size=3))
    axis /= np.linalg.norm(axis)
    angle = np.deg2rad(rng.uniform(-max_deg, max_deg))
    # Rodrigues' rotation of u about axis (axis is normal to u, so the dot term vanishes).
    return speed * (u * np.cos(angle) + np.cross(axis, u) * np.sin(angle))


def step_toward(current, goal, speed: float) -> np.ndarray:
    """The position delta of one control step toward `goal` at most `speed` m/s."""
    delta = np.asarray(goal, float) - np.asarray(current, float)
    dist = np.linalg.norm(delta)
    max_step = speed / CONTROL_HZ
    return delta if dist <= max_step else delta * (max_step / dist)


def commanded_pose(world) -> tuple[np.ndarray, np.ndarray]:
    """The controller's current target (position m, rotation matrix): where the operator holds the hand.

    A teleoperator always knows their own command; its difference from the actual TCP is the lag a blocked
    move shows (the impedance arm presses with stiffness x lag).
    """
    return world._target_pos.copy(), world._target_rot.copy()


class Expert:
    """What every expert holds: its env, its seed, whether it may feel, its parameters and its phase.

    Subclasses implement reset(obs, info), which takes the one noisy look at the scene, and act(obs).
    """

    def __init__(self, env, seed: int = 0, touch: bool = True, **params):
        self.env, self.world, self.touch = env, env.world, touch
        self.params = ExpertParams(**params)
        self.seed = seed
        self.phase = "approach"
