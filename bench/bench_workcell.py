"""Real-time factor of one environment on one core: 4 cameras at 30 Hz, skin at 100 Hz.

Prints the time split (physics, rendering, arm control, contact extraction, skin model), the
ratio of our env step to a bare PyBullet loop doing the same physics and rendering, and the
real-time factor of two processes running at once (one per core).

    python bench/bench_workcell.py --steps 100
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import time

import numpy as np
import pybullet as p

from schema import CAMERAS, CONTROL_HZ
from sim import make_env, robot
from sim.tasks.base import Task
from sim.world import DT_SUB, STEPS_PER_CONTROL, SUBSTEPS, TASK_CENTRE, Workcell


class PegTask(Task):
    """A peg held above a block, the scene the insertion tasks resemble."""

    name = "bench_peg"

    def sample_config(self, rng):
        return {}

    def build(self, world, config, variation):
        cx, cy = TASK_CENTRE
        world.add_box((0.05, 0.05, 0.02), (cx, cy, 0.02), colour=(0.2, 0.4, 0.9, 1))
        peg = world.add_box((0.006, 0.006, 0.03), (cx, cy, 0.5), mass=0.05, colour=(0.9, 0.3, 0.2, 1))
        world.reset_robot((cx, cy, 0.10), (1, 0, 0, 0), opening=0.03)
        world.grasp(peg, (0, 0, -0.01), (0, 0, 0, 1), force=15.0)

    def status(self, world):
        return False, None


def skin_available() -> bool:
    try:
        import sim.skin  # noqa: F401
        return True
    except ImportError:
        return False


def run_env(steps: int, core: int | None = None) -> dict:
    if core is not None:
        os.sched_setaffinity(0, {core})
    sensors = ("skin",) if skin_available() else ()
    env = make_env(PegTask(), sensors=sensors, camera_hz=30)
    env.reset(seed=0)
    world = env.world
    world.timers = dict.fromkeys(world.timers, 0.0)
    rng = np.random.default_rng(0)
    # Slow wandering plus a descent that ends pressing the peg on the block: free motion and contact.
    actions = [np.concatenate([rng.normal(0, 0.002, 2), [-0.004 if i < steps // 2 else 0.0], rng.normal(0, 0.01, 3), [1.0]])
               for i in range(steps)]
    tic = time.perf_counter()
    for a in actions:
        env.step(a)
    wall = time.perf_counter() - tic
    env.close()
    return {"wall": wall, "sim": steps / CONTROL_HZ, "timers": world.timers, "skin": env.timers["skin"],
            "sensors": sensors}


def run_bare(steps: int) -> float:
    """The same scene, physics steps and renders, with PyBullet's own motors holding the arm."""
    world = Workcell(sensors=("skin",), camera_hz=30)
    PegTask().build(world, {}, None)
    c, body = world.client, world.body
    q = [p.getJointState(body, j, physicsClientId=c)[0] for j in world.robot["arm"]]
    p.setJointMotorControlArray(body, world.robot["arm"], p.POSITION_CONTROL, targetPositions=q,
                                forces=list(robot.JOINT_EFFORTS), physicsClientId=c)
    view = world.camera_window
    frame_steps = {(k + 1) * STEPS_PER_CONTROL // view for k in range(view)}
    tic = time.perf_counter()
    for _ in range(steps):
        for i in range(1, STEPS_PER_CONTROL + 1):
            for _ in range(SUBSTEPS):
                p.stepSimulation(physicsClientId=c)
            if i in frame_steps:
                for cam in CAMERAS:
                    world.render(cam)
    wall = time.perf_counter() - tic
    world.close()
    return wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100, help="10 Hz control steps per run")
    args = ap.parse_args()
    print(f"physics {1 / DT_SUB:.0f} Hz ({SUBSTEPS} substeps of each 240 Hz step), 4 cameras at 30 Hz, "
          f"{args.steps} control steps = {args.steps / CONTROL_HZ:.1f} s simulated")

    os.sched_setaffinity(0, {0})
    one = run_env(args.steps)
    bare = run_bare(args.steps)
    per_step = one["wall"] / args.steps * 1000
    print(f"one process, one core: real-time factor {one['sim'] / one['wall']:.2f} ({per_step:.1f} ms per control step)")
    split = dict(one["timers"], skin=one["skin"])
    for name, t in split.items():
        print(f"  {name:9s} {t / args.steps * 1000:6.2f} ms/step  {100 * t / one['wall']:5.1f} %")
    other = one["wall"] - sum(split.values())
    print(f"  {'other':9s} {other / args.steps * 1000:6.2f} ms/step  {100 * other / one['wall']:5.1f} %")
    if "skin" not in one["sensors"]:
        print("  (sim/skin.py is not on this branch: skin = 0; contacts are still extracted)")
    print(f"bare PyBullet loop (same physics + renders): {bare / args.steps * 1000:.1f} ms per control step; "
          f"env / bare = {one['wall'] / bare:.2f}")

    with mp.get_context("spawn").Pool(2) as pool:
        both = pool.starmap(run_env, [(args.steps, 0), (args.steps, 1)])
    print("two processes, one core each: real-time factors " + ", ".join(f"{r['sim'] / r['wall']:.2f}" for r in both))


if __name__ == "__main__":
    main()
