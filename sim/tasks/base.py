"""The contract between the workcell (sim/world.py, sim/env.py) and a task (sim/tasks/<name>.py).

A task owns its fixtures, its held object, its configuration space and its success check.
The workcell owns the robot, the gripper, the sensors, the cameras and the clock.
"""
from __future__ import annotations

import numpy as np


class Task:
    name: str = ""
    variations: tuple[str, ...] = ()  # allowed --variation names (None means in-domain)
    max_steps: int = 300  # 10 Hz control steps before a timeout

    def sample_config(self, rng: np.random.Generator) -> dict:
        """A random recording configuration (JSON-serialisable: target pose, book order, grasp offset...)."""
        raise NotImplementedError

    def held_out_configs(self) -> list[dict]:
        """The 10 fixed evaluation configurations, never produced by sample_config."""
        raise NotImplementedError

    def build(self, world, config: dict, variation: str | None) -> None:
        """Spawn fixtures and the held object into `world`, put the robot in its start pose, grasp."""
        raise NotImplementedError

    def on_physics_step(self, world) -> None:
        """Called after every physics step (track episode-long penetration here). Optional."""

    def status(self, world) -> tuple[bool, str | None]:
        """(success, failure reason or None), checked after every control step."""
        raise NotImplementedError
