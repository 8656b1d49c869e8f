"""Rollout throughput: held-out rollouts per minute with 1 and 2 workers, and control steps per second.

    python -m bench.bench_rollout [--task plug] [--modalities cam,wrist,skin] [--preset quick]
                                  [--episodes 4] [--max-steps 150] [--ckpt RUN]

Without --ckpt it times an untrained policy of the preset (the cost of a step does not depend on the
weights). Worker start-up (model load, PyBullet world) is inside the measured time, as in a real run. An untrained policy never succeeds, so every rollout runs to the step cap: a failed rollout
of the full task limit costs (limit / max_steps) times the measured rollout.
"""
import json
import shutil
import tempfile
import time
from pathlib import Path

import torch
import typer
from typer.testing import CliRunner

import evaluate
import visk
from sim.tasks import TASKS


def untrained_checkpoint(path: Path, task: str, modalities: str, preset: str) -> None:
    config = visk.make_config(preset, modalities)
    sensors = [s for s in ("skin", "digit") if s in config["modalities"]]
    torch.manual_seed(0)
    policy = visk.Policy(config)
    # Moves of at most 1 mm and 0.2 deg a step with the gripper closed: an untrained policy wanders but
    # stays in the workcell for the whole capped episode, which is what a timing needs.
    policy.set_stats({"action_centre": [0.0] * 6 + [1.0], "action_half_range": [1e-3] * 3 + [3.5e-3] * 3 + [0.0]})
    torch.save({"config": config, "model": policy.state_dict(),
                "run": {"task": task, "sensors": sensors, "seed": 0}}, path)


def main(task: str = "plug", modalities: str = "cam,wrist,skin", preset: str = "quick", episodes: int = 4,
         max_steps: int = 150, ckpt: Path = typer.Option(None, help="a trained run instead of an untrained policy")):
    tmp = Path(tempfile.mkdtemp())
    try:
        if ckpt is None:
            ckpt = tmp / "run"
            (ckpt / "checkpoints").mkdir(parents=True)
            untrained_checkpoint(ckpt / "checkpoints" / "last.pt", task, modalities, preset)
        rates = {}
        for workers in (1, 2):
            name = f"bench_w{workers}"
            args = ["run", "--ckpt", str(ckpt), "--episodes", str(episodes), "--max-steps", str(max_steps),
                    "--workers", str(workers), "--name", name]
            tic = time.perf_counter()
            result = CliRunner().invoke(evaluate.app, args)
            wall = time.perf_counter() - tic
            if result.exit_code:
                raise SystemExit(result.output)
            run_dir = ckpt.parent.parent if ckpt.suffix == ".pt" else ckpt
            out = run_dir / "eval" / f"{name}.json"
            results = json.loads(out.read_text())["results"]
            out.unlink()  # a benchmark leaves no results in a user's run
            steps = sum(r["steps"] for r in results)
            rates[workers] = len(results) / wall * 60
            print(f"{workers} worker(s): {len(results)} rollouts, {steps} control steps in {wall:.0f} s = "
                  f"{rates[workers] / workers:.2f} rollouts/min per worker, {steps / wall / workers:.1f} steps/s "
                  f"per worker")
        limit = TASKS[task].max_steps
        print(f"speed-up 1 -> 2 workers: {rates[2] / rates[1]:.2f}x; ten failed {limit}-step rollouts at 2 workers: "
              f"~{10 / rates[2] * limit / max_steps:.1f} min")
    finally:
        shutil.rmtree(tmp)


if __name__ == "__main__":
    typer.run(main)
