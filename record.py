"""record.py: demonstrations from the scripted expert, written to a zarr episode store.

\b
    python record.py --task card                      # the paper's 90 card demos -> demos/card.zarr
    python record.py --task plug --quick --workers 2  # the small set the quick reproduction trains on
    python record.py --task plug --resume             # carry on after a Ctrl-C or a kill
    python record.py --summary demos/plug.zarr        # inspect a store without loading it

Attempt j always runs from the same seed, derived from (--seed, task, j), whatever --workers is;
only successful attempts are kept, in attempt order, so any worker count writes the same store.
Each episode is committed atomically as it finishes: an interrupted run loses nothing finished.
"""
from __future__ import annotations

import multiprocessing as mp
import signal
import sys
import time
from pathlib import Path

import numpy as np
import typer
from tqdm import tqdm

import schema
from data.store import EpisodeStore, StoreError

QUICK_EPISODES = 30  # --quick: demos per task for the CPU reproduction
QUICK_CAMERA_HZ = 10  # --quick: one frame per control step (the policy sees only the latest)
MAX_ATTEMPTS_FACTOR = 3  # give up when the expert needs more than 3 attempts per kept demo

app = typer.Typer(add_completion=False, rich_markup_mode=None)


def attempt_seed(seed: int, task: str, attempt: int) -> int:
    return int(np.random.SeedSequence([seed, schema.TASKS.index(task), attempt]).generate_state(1)[0])


_ENV = {}  # settings -> environment: one per worker process, reused across its episodes


def record_attempt(settings: dict, attempt: int) -> tuple[int, dict | None, dict]:
    """Run the expert once. Returns (attempt, arrays or None on failure, info)."""
    from sim import make_env
    from sim.experts import make_expert

    key = repr(sorted(settings.items()))
    if key not in _ENV:
        _ENV.clear()
        _ENV[key] = make_env(settings["task"], sensors=settings["sensors"], variation=settings["variation"],
                             camera_hz=settings["camera_hz"], skin_instance=settings["skin_instance"])
    env = _ENV[key]
    seed = attempt_seed(settings["seed"], settings["task"], attempt)
    config = env.task.sample_config(np.random.default_rng(seed))
    info = {"attempt": attempt, "seed": seed, "config": config, "variation": settings["variation"]}
    steps = {k: [] for k in schema.data_keys(settings["sensors"], settings["camera_hz"])}
    try:
        obs, reset_info = env.reset(config=config, seed=seed)
        expert = make_expert(env, seed=seed)
        expert.reset(obs, reset_info)
        done = False
        while not done:
            action = expert.act(obs)
            for k in steps:
                steps[k].append(action if k == "action" else obs[k])
            obs, _, terminated, truncated, step_info = env.step(action)
            done = terminated or truncated
        failure = step_info["failure"] or ("timeout" if not step_info["success"] else None)
    except (ValueError, FloatingPointError, RuntimeError) as e:  # a physics blow-up fails the attempt, not the run
        failure = f"error: {e}"
    info["failure"] = failure
    if failure is not None:
        return attempt, None, info
    return attempt, {k: np.stack(v) for k, v in steps.items()}, info


def default_out(task: str, sensors: tuple, variation: str | None, quick: bool) -> Path:
    name = "-".join([task] + ([variation] if variation else []) + (["digit"] if "digit" in sensors else [])
                    + (["quick"] if quick else []))
    return Path("demos") / f"{name}.zarr"


def print_summary(path: Path) -> None:
    store = EpisodeStore.open(path)
    s, rec = store.summary(), store.attrs.get("recording", {})
    rows = [("store", s["path"]), ("task", s["task"]), ("sensors", ",".join(s["sensors"]) or "none"),
            ("rates (Hz)", ", ".join(f"{k} {v}" for k, v in s["rates"].items())), ("episodes", s["episodes"]),
            ("steps (10 Hz)", s["steps"]),
            ("length min/mean/max", f"{s['length_min']} / {s['length_mean']:.1f} / {s['length_max']}"),
            ("kept / attempts", f"{s['episodes']} / {rec.get('attempts', '?')}"),
            ("variation", rec.get("variation") or "none"), ("seed", rec.get("seed", "?")),
            ("size", f"{s['bytes'] / 1e6:.1f} MB ({s['bytes'] / max(s['episodes'], 1) / 1e6:.2f} MB/episode)"),
            ("keys", ", ".join(s["keys"])), ("digest", store.digest())]
    width = max(len(r[0]) for r in rows)
    for name, value in rows:
        print(f"{name:<{width}}  {value}")


@app.command(help=__doc__)
def main(
    task: str = typer.Option(None, help=f"one of {', '.join(schema.TASKS)}"),
    episodes: int = typer.Option(None, help="demos to keep (default: the paper's count, or 30 with --quick)"),
    sensors: str = typer.Option("skin", help="tactile hardware: skin, digit"),
    variation: str = typer.Option(None, help="a named task variation (Table II)"),
    seed: int = typer.Option(0, help="root seed; attempt j runs from a seed derived from (seed, task, j)"),
    workers: int = typer.Option(1, help="parallel processes, each with its own PyBullet client"),
    out: Path = typer.Option(None, help="store path (default demos/<task>[-variation][-digit][-quick].zarr)"),
    resume: bool = typer.Option(False, help="continue an interrupted recording up to --episodes"),
    quick: bool = typer.Option(False, help=f"quick reproduction set: {QUICK_EPISODES} demos, cameras at {QUICK_CAMERA_HZ} Hz"),
    video: int = typer.Option(0, help="also write the first K kept episodes as mp4 beside the store"),
    skin_instance: int = typer.Option(0, help="which simulated skin is on the finger"),
    summary: Path = typer.Option(None, help="print what a store holds and exit"),
):
    if summary is not None:
        try:
            print_summary(summary)
        except StoreError as e:
            raise typer.BadParameter(str(e), param_hint="--summary")
        return
    if task not in schema.TASKS:
        raise typer.BadParameter(f"unknown task {task!r}; allowed: {', '.join(schema.TASKS)}", param_hint="--task")
    try:
        sensor_names = schema.parse_sensors(sensors)
    except ValueError as e:
        raise typer.BadParameter(str(e), param_hint="--sensors")
    from sim.experts import expert_class
    from sim.tasks import TASKS

    try:
        expert_class(task)
    except ValueError as e:
        raise typer.BadParameter(str(e), param_hint="--task")

    if variation is not None and variation not in TASKS[task].variations:
        raise typer.BadParameter(f"unknown variation {variation!r} for {task}; allowed: {', '.join(TASKS[task].variations)}",
                                 param_hint="--variation")
    if workers < 1:
        raise typer.BadParameter("must be at least 1", param_hint="--workers")
    n_target = episodes if episodes is not None else (QUICK_EPISODES if quick else schema.DEMO_COUNTS[task])
    if n_target < 1:
        raise typer.BadParameter("must be at least 1", param_hint="--episodes")
    camera_hz = QUICK_CAMERA_HZ if quick else schema.CAMERA_HZ
    settings = {"task": task, "sensors": sensor_names, "variation": variation, "seed": seed,
                "camera_hz": camera_hz, "skin_instance": skin_instance}
    out = out or default_out(task, sensor_names, variation, quick)

    recording = {k: (list(v) if isinstance(v, tuple) else v) for k, v in settings.items()}
    if out.exists():
        if not resume:
            raise typer.BadParameter(f"{out} exists; pass --resume to continue it or choose another --out", param_hint="--out")
        try:
            store = EpisodeStore.open(out, mode="a")
        except StoreError as e:
            raise typer.BadParameter(str(e), param_hint="--out")
        theirs = {k: v for k, v in store.attrs.get("recording", {}).items() if k != "attempts"}
        if theirs != recording:
            diff = ", ".join(f"{k}: {theirs.get(k)!r} there vs {v!r} now" for k, v in recording.items() if theirs.get(k) != v)
            raise typer.BadParameter(f"{out} was recorded with other settings ({diff}); choose another --out", param_hint="--out")
        next_attempt = store.meta(len(store) - 1)["info"]["attempt"] + 1 if len(store) else 0
    else:
        out.parent.mkdir(parents=True, exist_ok=True)
        store = EpisodeStore.create(out, task=task, sensors=sensor_names, camera_hz=camera_hz,
                                    attrs={"recording": {**recording, "attempts": 0}})
        next_attempt = 0

    if len(store) >= n_target:
        print(f"{out} already holds {len(store)} demos (asked for {n_target}); nothing to record")
        return
    kept_before, tic = len(store), time.time()
    failures: dict[str, int] = {}
    attempts_limit = next_attempt + MAX_ATTEMPTS_FACTOR * (n_target - kept_before) + 10
    bar = tqdm(total=n_target, initial=kept_before, desc=f"record {task}", unit="demo", dynamic_ncols=True)
    pool = mp.get_context("spawn").Pool(workers) if workers > 1 else None
    attempt = next_attempt
    try:
        jobs = range(next_attempt, attempts_limit)
        results = (pool.imap(_record, [(settings, j) for j in jobs]) if pool
                   else (record_attempt(settings, j) for j in jobs))
        for attempt, arrays, info in results:  # in attempt order, whatever the worker count
            if arrays is None:
                reason = info["failure"].split(":")[0]
                failures[reason] = failures.get(reason, 0) + 1
            else:
                store.append_episode(arrays, seed=info["seed"], success=True, skin_instance=skin_instance, info=info)
                bar.update(1)
                if len(store) <= video:
                    from data.video import write_episode_video

                    write_episode_video(out.parent / f"{out.stem}-ep{len(store) - 1:03d}.mp4", arrays,
                                        caption=f"{task} ep {len(store) - 1}")
            done = attempt + 1 - next_attempt
            rate = (len(store) - kept_before) / max(done, 1)
            bar.set_postfix_str(f"success {rate:.0%}, {(len(store) - kept_before) / max(time.time() - tic, 1e-9) * 60:.1f}/min")
            store.root.attrs["recording"] = {**recording, "attempts": attempt + 1}
            if len(store) >= n_target:
                break
    except KeyboardInterrupt:
        bar.close()
        print(f"interrupted: {len(store)} episodes kept in {out}; run again with --resume to continue", file=sys.stderr)
        raise typer.Exit(130)
    finally:
        if pool:
            pool.terminate()
    bar.close()
    wall = time.time() - tic
    attempts = attempt + 1 - next_attempt
    s = store.summary()
    print(f"kept {len(store) - kept_before} new demos ({len(store)} in store) from {attempts} attempts in {wall:.0f} s; "
          f"failures: {failures or 'none'}; {s['bytes'] / 1e6:.1f} MB at {out}")
    if len(store) < n_target:
        print(f"error: the expert failed too often ({attempts} attempts for {len(store) - kept_before} demos)", file=sys.stderr)
        raise typer.Exit(1)


def _record(args):
    return record_attempt(*args)


if __name__ == "__main__":
    # A scheduler's SIGTERM stops a recording as Ctrl-C does: what is recorded stays, the workers are stopped.
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    app()
