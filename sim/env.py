"""A gymnasium-style environment over the workcell: `make_env(task, ...)`, reset, step.

Observations are keyed by the schema's names: each camera -> (window, 128, 128, 3) uint8,
"proprio" -> (8,) float32, and "skin" -> (10, 15) float32 microtesla when the skin is on.
Every reset rebuilds the physics world from scratch, so an episode depends only on its seed
and configuration: two resets with one seed give identical images and readings.
"""
from __future__ import annotations

import time

import numpy as np

from schema import CAMERAS, SENSORS
from sim.tasks.base import Task
from sim.world import Workcell


def _resolve_task(task) -> Task:
    if isinstance(task, Task):
        return task
    if isinstance(task, str):
        import sim.tasks

        registry = getattr(sim.tasks, "TASKS", {})  # name -> Task class, filled by sim/tasks/
        if task not in registry:
            raise ValueError(f"unknown task {task!r}; registered: {', '.join(registry) or 'none'}")
        return registry[task]()
    raise ValueError(f"task must be a registered name or a Task instance, got {type(task).__name__}")


class Env:
    def __init__(self, task, sensors=("skin",), variation=None, seed: int = 0, camera_hz: int = 30,
                 skin_instance: int = 0):
        self.task = _resolve_task(task)
        self.sensors = tuple(sensors)
        bad = [s for s in self.sensors if s not in SENSORS]
        if bad:
            raise ValueError(f"unknown sensor {bad[0]!r}; allowed: {', '.join(SENSORS)}")
        if "digit" in self.sensors:
            raise NotImplementedError("DIGIT images are not wired into the env yet; "
                                      "Workcell(sensors=('digit',)).gel_poses() is the hook for sim/digit.py")
        if variation is not None and variation not in self.task.variations:
            allowed = ", ".join(self.task.variations) or "none"
            raise ValueError(f"unknown variation {variation!r} for task {self.task.name!r}; allowed: {allowed}")
        if camera_hz < 0:
            raise ValueError(f"camera_hz must be 0 (no images) or a positive multiple of 10, got {camera_hz}")
        self.variation = variation
        self.skin_instance = skin_instance
        self.world = Workcell(sensors=self.sensors, camera_hz=camera_hz, seed=seed)
        self.timers = {"skin": 0.0}  # wall s spent in the skin model
        self._rng = np.random.default_rng(seed)
        self._skin = None
        self.steps = 0

    def reset(self, config: dict | None = None, seed: int | None = None):
        """New episode: (obs, info). seed reseeds the episode stream; config overrides the sampled one."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        episode_seed = int(self._rng.integers(2**31))
        if config is None:
            config = self.task.sample_config(self._rng)
        self.world.reset_scene()
        self.task.build(self.world, config, self.variation)
        self.world.add_step_callback(self.task.on_physics_step)
        if "skin" in self.sensors:
            from sim.skin import SkinModel  # lazy: only skin runs need the magnetics model

            self._skin = SkinModel(instance=self.skin_instance, noise=True, seed=episode_seed)
        self.steps = 0
        obs = self._observe(self.world.snapshot())
        return obs, {"config": config, "seed": episode_seed, "success": False, "failure": None}

    def step(self, action):
        samples = self.world.step(action)
        self.steps += 1
        success, failure = self.task.status(self.world)
        terminated = bool(success or failure is not None)
        truncated = (not terminated) and self.steps >= self.task.max_steps
        obs = self._observe(samples)
        return obs, float(success), terminated, truncated, {"success": bool(success), "failure": failure}

    def close(self) -> None:
        self.world.close()

    def _observe(self, samples) -> dict[str, np.ndarray]:
        obs = {cam: samples.images[cam] for cam in CAMERAS if cam in samples.images}  # none at camera_hz=0
        obs["proprio"] = self.world.proprio()
        if "skin" in self.sensors:
            obs["skin"] = self._read_skin(samples)
        return obs

    def _read_skin(self, samples) -> np.ndarray:
        """The ONE place the skin model is called: one reading per 10 ms interval."""
        tic = time.perf_counter()
        readings = [self._skin.read(contacts, finger_rot=rot, t=t)
                    for contacts, rot, t in zip(samples.pad_contacts, samples.pad_rot, samples.pad_t)]
        self.timers["skin"] += time.perf_counter() - tic
        return np.stack(readings).astype(np.float32)


def make_env(task, sensors=("skin",), variation=None, seed: int = 0, camera_hz: int = 30, skin_instance: int = 0) -> Env:
    """task: a name in sim.tasks.TASKS or a Task instance; sensors: ("skin",) or ()."""
    return Env(task, sensors=sensors, variation=variation, seed=seed, camera_hz=camera_hz, skin_instance=skin_instance)
