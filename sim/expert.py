"""Run a scripted expert and print its success: `python -m sim.expert --task plug --episodes 50`.

    --held-out   the task's 10 fixed evaluation configurations (--episodes caps how many)
    --no-touch   the same expert and perception error without contact feedback
    --seed S     episode seeds S, S+1, ...: configuration, perception error and noise all follow from them

One line per episode (configuration seed, outcome, steps, the expert's last phase), last line `success K/N`.
Physics only (no cameras, no skin model): the experts read the pad's contact forces, not images.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from schema import TASKS
from sim.env import make_env
from sim.experts import make_expert


def run_episode(env, config: dict, seed: int, touch: bool = True) -> dict:
    """One expert episode; returns {success, failure, steps, phase, phases (per step)}."""
    obs, info = env.reset(config=config, seed=seed)
    expert = make_expert(env, seed=seed, touch=touch)
    expert.reset(obs, info)
    phases, done, step_info = [], False, {"success": False, "failure": None}
    while not done:
        action = expert.act(obs)
        phases.append(expert.phase)
        obs, _, terminated, truncated, step_info = env.step(action)
        done = terminated or truncated
    failure = step_info["failure"] or (None if step_info["success"] else "timeout")
    return {"success": step_info["success"], "failure": failure, "steps": len(phases), "phase": phases[-1],
            "phases": phases}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--task", required=True, choices=TASKS)
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--held-out", action="store_true")
    ap.add_argument("--no-touch", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--variation", default=None)
    args = ap.parse_args(argv)
    if args.episodes < 1:
        raise SystemExit(f"--episodes must be >= 1, got {args.episodes}")
    env = make_env(args.task, sensors=(), variation=args.variation, camera_hz=0)
    if args.held_out:
        configs = env.task.held_out_configs()[:args.episodes]
    else:
        configs = [env.task.sample_config(np.random.default_rng(args.seed + i)) for i in range(args.episodes)]
    wins = 0
    for i, config in enumerate(configs):
        tic = time.perf_counter()
        r = run_episode(env, config, seed=args.seed + i, touch=not args.no_touch)
        wins += r["success"]
        outcome = "ok" if r["success"] else f"FAIL ({r['failure']})"
        print(f"episode {i:3d} seed {args.seed + i:5d}: {outcome:40s} steps {r['steps']:3d} "
              f"phase {r['phase']:9s} {time.perf_counter() - tic:5.1f} s", flush=True)
    env.close()
    print(f"success {wins}/{len(configs)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
