"""Where rigid contact leaves a pinch open, and what the skin reads of it.

    python -m bench.pinch --task usb [--episodes 10] [--seed 0]

Two rigid pads squeezing a rigid object fix the object's balance, but not where the two pads' forces sit
together: shifting both pads' centres of pressure by the same amount (a force pair on one line) changes
nothing the object feels, so Bullet's contact manifold leaves that common position wherever its points
happened to be made. Read raw, a jump of that common position is a touch nothing made; the skin reads the
pinch as two compliant pads share it instead (sim/world.py resolve_pinch), which this bench checks.

Per expert episode (record.py's attempt seeds, so episode i is attempt i of `record.py --seed S`), after each
control step: both pads' centres of pressure in the skin pad's frame; the steps where their common position
(the mean of the two) moved more than --jump-mm, and the phase they fell in (a jump is the open position
moving unless the contact patch itself moved, the object slipping in the grasp); the steps where the centre of
pressure the skin reads (world.pad_contacts(), the pinch resolved as two compliant pads: sim/world.py
resolve_pinch) moved as far, which only the pair's moment or the patch moves; and how far the skin reads from
its reset baseline during the free start (control steps FREE: the hand is still well above any fixture), as
the median over those steps of the largest chip change. Physics only: no cameras, no policy.
"""
import sys
from pathlib import Path

import numpy as np
import pybullet as p
import typer

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import record  # noqa: E402
import visk  # noqa: E402
from schema import SKIN_CHIPS  # noqa: E402
from sim import make_env  # noqa: E402
from sim.experts import make_expert  # noqa: E402
from sim.tasks import TASKS  # noqa: E402
from sim.tasks.held import HeldObjectTask  # noqa: E402
from sim.world import contact_rows  # noqa: E402

HELD_TASKS = tuple(name for name, task in TASKS.items() if issubclass(task, HeldObjectTask))  # start pinched
FREE = slice(2, 11)  # control steps 2-10 of the approach: 1 s in, the hand still moving through free air


def centre_of_pressure(rows: np.ndarray) -> tuple[float, np.ndarray]:
    """Contact rows (N, 5) [x_mm, y_mm, normal_N, ...] -> (total normal force N, centre of pressure (2,) mm)."""
    force = float(rows[:, 2].sum()) if len(rows) else 0.0
    if force <= 0.0:
        return 0.0, np.full(2, np.nan)
    return force, (rows[:, :2] * rows[:, 2:3]).sum(0) / force


def pad_centres(world) -> np.ndarray:
    """(2, 2) mm: the skin pad's and the other pad's centre of pressure from the held object, both in the
    skin pad's frame (the other pad faces it, so its points project onto the same plane)."""
    origin, rot = world.pad_pose()
    points = p.getContactPoints(physicsClientId=world.client)
    out = []
    for tip in (world.robot["left_tip"], world.robot["right_tip"]):
        c = contact_rows(points, (world.body, tip), origin, rot)
        out.append(centre_of_pressure(c.rows[c.bodies != world.body])[1])
    return np.array(out)


def chip_change(skin: np.ndarray, baseline: np.ndarray) -> np.ndarray:
    """(T, 10, 15) readings -> (T,) uT: per control step, the largest chip's mean change from the baseline."""
    change = (skin.mean(1) - baseline).reshape(len(skin), len(SKIN_CHIPS), 3)
    return np.linalg.norm(change, axis=2).max(1)


def episode(env, seed: int, jump_mm: float) -> dict:
    """One expert episode: its steps, success, jumps [(control step, phase, mm)] and free-start skin change."""
    config = env.task.sample_config(np.random.default_rng(seed))
    obs, info = env.reset(config=config, seed=seed)
    expert = make_expert(env, seed=seed)
    expert.reset(obs, info)
    baseline = visk.skin_baseline(obs["skin"])  # as a policy's: the reset readings
    skin, phases, done = [], [], False
    common, read = [pad_centres(env.world).mean(0)], [centre_of_pressure(env.world.pad_contacts())[1]]
    while not done:
        phases.append(expert.phase)
        obs, _, terminated, truncated, step_info = env.step(expert.act(obs))
        done = terminated or truncated
        skin.append(obs["skin"])
        common.append(pad_centres(env.world).mean(0))
        read.append(centre_of_pressure(env.world.pad_contacts())[1])

    def jumps(track):
        moved = np.linalg.norm(np.diff(np.array(track), axis=0), axis=1)
        return [(int(k) + 1, phases[k], float(moved[k])) for k in np.flatnonzero(moved > jump_mm)]

    return {"steps": len(skin), "success": bool(step_info["success"]), "jumps": jumps(common),
            "read_jumps": jumps(read), "free_ut": float(np.median(chip_change(np.array(skin)[FREE], baseline)))}


def main(task: str = typer.Option(..., help=f"a task that starts pinched: {', '.join(HELD_TASKS)}"),
         episodes: int = typer.Option(10, help="expert episodes (record.py's attempts 0..N-1)"),
         seed: int = typer.Option(0, help="record.py's --seed"),
         jump_mm: float = typer.Option(2.0, help="a common centre of pressure moving more in one step is a jump")):
    if task not in HELD_TASKS:
        raise typer.BadParameter(f"unknown or unpinched task {task!r}; allowed: {', '.join(HELD_TASKS)}",
                                 param_hint="--task")
    if episodes < 1:
        raise typer.BadParameter("must be at least 1", param_hint="--episodes")
    env = make_env(task, sensors=("skin",), camera_hz=0)
    print(f"| episode | steps | expert | common-position jumps > {jump_mm:g} mm (step, phase, mm) | "
          f"skin-read jumps | free start, largest chip change uT |")
    print("|---|---|---|---|---|---|")
    rows = []
    for i in range(episodes):
        r = episode(env, record.attempt_seed(seed, task, i), jump_mm)
        rows.append(r)
        jumps, read = (", ".join(f"{t} {ph} {mm:.1f}" for t, ph, mm in r[k]) or "-" for k in ("jumps", "read_jumps"))
        print(f"| {i} | {r['steps']} | {'ok' if r['success'] else 'failed'} | {jumps} | {read} | "
              f"{r['free_ut']:.0f} |", flush=True)
    env.close()
    free = np.array([r["free_ut"] for r in rows])
    print(f"{sum(bool(r['jumps']) for r in rows)} of {episodes} episodes jump "
          f"({sum(len(r['jumps']) for r in rows)} jumps), the skin's read centre in "
          f"{sum(bool(r['read_jumps']) for r in rows)} ({sum(len(r['read_jumps']) for r in rows)}); free start off its baseline by more than 20 uT in "
          f"{(free > 20).sum()} (median {np.median(free):.0f} uT, largest {free.max():.0f} uT)")


if __name__ == "__main__":
    typer.run(main)
