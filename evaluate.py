"""evaluate.py: roll trained policies out on held-out configurations and tabulate them as the paper does.

\b
    python evaluate.py run --ckpt runs/plug_cam-wrist-skin_quick_s0          # 10 held-out configs
    python evaluate.py run --ckpt RUN --configs random --config-seed 7 --episodes 20
    python evaluate.py table runs/*                                          # Table I (+ II, + each run's rollouts)
    python evaluate.py compare-sensors --task plug runs/*                    # AnySkin vs DIGIT
    python evaluate.py reproduce --quick                                     # record -> train -> evaluate -> table

A run's results land in RUN/eval/<name>.json: one row per episode (config id, success, failure,
steps, wall time, closest_mm: how near the held object came to lining up with its hole or slot
while at the fixture's face, negative = inside; lined_up: whether it came within the success check's
tolerance of it at some step, pushed home or not; plug and usb also face_offset_mm, face_path_mm and
face_command_mm: the median distance of the pins from their holes' centres while at the face, how far
they slid there, and the median sideways move the policy commanded a step there (a search that commands
less than friction lets through stalls), i.e. where the policy searched and how much; and touch_offset_mm
and touch_toward_mm: how far off the pins were when the held object first touched the fixture, and the
median component towards the holes of the sideways moves commanded in the 3 s after (negative: away),
i.e. whether what the policy felt sent it on to the holes or held it where it landed; book instead:
tilt_deg and out_mm, the target book's largest tilt and how far its back came out of the rack,
other_tilt_deg and other_out_mm, the same for whichever other book went furthest, and press_n, the
largest force of the hand on the target book before the policy first opens the gripper: the press
that pivots it, which too weak lets it fall back upright) and the
aggregate (successes out of the episodes run, seeds, skin instance). The tables count an evaluation of
the held-out set only when it ran all of its configurations, and never a diagnostic run. `--trace K` also
writes the first K rollouts step by step to RUN/eval/<name>-cfgN-trace.csv (the TCP, the controller's lag
behind the hand's target, the gripper command and, for book, the books' progress), from the rollout the
results row comes from: a trace taken apart from evaluate (another thread count, another skin) need not be.
"""
from __future__ import annotations

import csv
import json
import multiprocessing as mp
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import typer
from tqdm import tqdm

import schema

app = typer.Typer(add_completion=False, help=__doc__, rich_markup_mode=None, no_args_is_help=True)

EVAL_CAMERA_HZ = 10  # the policy sees only each step's latest frame, which is the same at any camera rate
RANDOM_CONFIG_SEED_BASE = 10**6  # --configs random draws from seeds far above any recording attempt's
AT_FACE = 2e-3  # m: held object this close above the fixture's face (or in it) counts for closest_mm
TOUCH_STEPS = 3 * schema.CONTROL_HZ  # control steps after the first touch of the fixture over which touch_toward_mm is taken
HELD_OUT = 10  # configurations in every task's fixed held-out set (`held_out` in sim/tasks/*.py)
NEW_SKIN_TASKS = {"book": 1}  # the paper evaluated book retrieval with a new skin after the first tore
TACTILE_ROWS = ("none", "skin", "digit")
TABLE_MODALITIES = (("cam",), ("cam", "proprio"), ("cam", "wrist"), ("cam", "wrist", "proprio"))
PAPER_TABLE_I = {  # the paper's Table I, successes out of 10 (mean, std over 3 seeds): plug, usb, card, book
    ("none", "cam"): ((0.0, 0.0), (0.7, 0.6), (3.3, 1.6), (2.0, 1.0)),
    ("none", "cam,proprio"): ((0.0, 0.0), (0.0, 0.0), (3.0, 1.0), (0.6, 0.5)),
    ("none", "cam,wrist"): ((3.6, 0.5), (2.3, 2.0), (1.3, 0.5), (3.3, 1.1)),
    ("none", "cam,wrist,proprio"): ((1.0, 1.0), (2.0, 1.0), (3.0, 1.7), (2.3, 1.5)),
    ("skin", "cam"): ((2.3, 1.1), (2.0, 1.0), (7.0, 1.7), (3.6, 2.5)),
    ("skin", "cam,proprio"): ((1.3, 0.5), (1.0, 1.0), (2.6, 1.5), (2.6, 0.5)),
    ("skin", "cam,wrist"): ((6.6, 1.5), (5.6, 1.5), (1.0, 1.0), (5.3, 2.0)),
    ("skin", "cam,wrist,proprio"): ((3.6, 1.5), (2.0, 1.0), (3.0, 1.7), (4.6, 2.0)),
    ("digit", "cam"): ((2.3, 0.5), (0.0, 0.0), None, None),
    ("digit", "cam,wrist"): ((1.6, 1.5), (0.3, 0.5), None, None),
}
PAPER_TABLE_II = {  # the paper's Table II, (vision-only, ViSk) out of 10, its best ViSk seed and that seed's
    # vision-only policy; our names for its variations: usb color/type = cable, color/size = stick2; card
    # color/texture = embossed, color/thickness = thin
    "plug": {"in-domain": (5, 8), "ground-pin": (1, 6), "shape": (2, 6), "size": (4, 6), "color": (1, 1)},
    "usb": {"in-domain": (4, 7), "cable": (1, 5), "stick2": (2, 4)},
    "card": {"in-domain": (5, 9), "color": (3, 8), "embossed": (3, 6), "thin": (1, 7)},
    "book": {"in-domain": (4, 7), "5-books": (2, 3), "11-books": (4, 6)},
}


# --- one rollout --------------------------------------------------------------------------
def tactile_of(modalities) -> str:
    return "skin" if "skin" in modalities else "digit" if "digit" in modalities else "none"


def latest(obs: dict) -> dict:
    """The env's windows -> what the policy reads: the last frame / reading of each stream."""
    return {k: (v if k == "proprio" else v[-1]) for k, v in obs.items()}


_WORKER = {}


def rollout(job: dict) -> dict:
    """One episode of a checkpoint on one configuration; never raises for a simulation failure."""
    import torch

    import visk
    from sim import make_env
    from sim.experts.feel import lag

    torch.set_num_threads(1)  # one core per worker; workers are the parallelism
    key = (job["ckpt"], job["sensors"], job["variation"], job["skin_instance"], job["ensemble_k"])
    if _WORKER.get("key") != key:
        _WORKER.clear()
        _WORKER.update(key=key, runner=visk.Runner(job["ckpt"], k=visk.ENSEMBLE_K if job["ensemble_k"] is None
                                                       else job["ensemble_k"]),
                       env=make_env(job["task"], sensors=job["sensors"], variation=job["variation"],
                                    camera_hz=EVAL_CAMERA_HZ, skin_instance=job["skin_instance"]))
    runner, env = _WORKER["runner"], _WORKER["env"]
    tic, steps, failure, success = time.time(), 0, None, False
    closest = np.inf  # m: the held object's smallest excess over its hole or slot edge at the face (plug, usb, card)
    deepest = -np.inf  # m: and how deep it got while lined up (a rollout can line up and never be pushed home)
    at_face, commanded = [], []  # plug, usb: the pins' offset from their holes (fixture plane), sideways command
    first_touch, after_touch = None, []  # plug, usb: that offset when the fixture is first touched; the commands after
    furthest = {}  # book: the largest tilt and pull-out of the target book and of the others (scene.progress())
    press, opened = -np.inf, False  # book: the hand's largest force on the target book before it first opens
    frames = [] if job["video"] else None
    trace = [] if job["trace"] else None
    try:
        obs, _ = env.reset(config=job["config"], seed=job["seed"])
        runner.reset(obs["skin"][:5] if "skin" in obs else None)
        still = obs["skin"][-1] if "skin" in obs else None
        done = False
        while not done:
            if frames is not None:
                frames.append(obs)
            inputs = latest(obs)
            if job["ablate_skin"]:  # the policy reads the reset reading all episode long: it feels nothing
                inputs["skin"] = still
            action = runner.act(inputs)
            if not np.all(np.isfinite(action)):
                raise FloatingPointError("the policy produced a non-finite action")
            if first_touch is not None and len(after_touch) < TOUCH_STEPS:
                after_touch.append(action[:2])
            opened |= bool(action[schema.GRIPPER] < 0.5)
            obs, _, terminated, truncated, info = env.step(action)
            steps += 1
            if hasattr(env.task.scene, "hand_force") and not opened:
                press = max(press, env.task.scene.hand_force())
            if hasattr(env.task.scene, "measure"):
                m = env.task.scene.measure()
                if first_touch is None and m.get("touch") and "offset" in m:
                    first_touch = m["offset"]
                if m["depth"] > -AT_FACE:
                    closest = min(closest, m["outside"])
                    if "offset" in m:
                        at_face.append(m["offset"])
                        commanded.append(action[:2])
                if m["outside"] <= env.task.scene.tol:  # in line with the holes, not down beside the fixture
                    deepest = max(deepest, m["depth"])
            progress = env.task.scene.progress() if hasattr(env.task.scene, "progress") else {}
            for k, v in progress.items():
                furthest[k] = max(furthest.get(k, -np.inf), v)
            if trace is not None:
                trace.append(trace_row(steps, env.world.tcp_pose()[0], lag(env.world), action, progress))
            done = terminated or truncated or steps >= job["max_steps"]
        success, failure = info["success"], info["failure"] or (None if info["success"] else "timeout")
    except (ValueError, FloatingPointError, RuntimeError) as e:  # a blow-up is this episode's failure
        failure = f"error: {e}"
    result = {"config_id": job["config_id"], "seed": job["seed"], "success": bool(success), "failure": failure,
              "steps": steps, "wall_s": round(time.time() - tic, 2),
              "closest_mm": round(closest * 1000, 2) if np.isfinite(closest) else None,
              **({"lined_up": bool(closest <= env.task.scene.tol)} if hasattr(env.task.scene, "measure") else {}),
              "deepest_mm": round(deepest * 1000, 2) if np.isfinite(deepest) else None,
              **face_search(at_face, commanded), **touch_response(first_touch, after_touch),
              **{k: round(float(v), 1) for k, v in furthest.items()},
              **({"press_n": round(float(press), 1)} if np.isfinite(press) else {})}
    if trace:
        Path(job["trace"]).parent.mkdir(parents=True, exist_ok=True)
        with open(job["trace"], "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(trace[0]))
            writer.writeheader()
            writer.writerows(trace)
    if frames:
        from data.video import write_episode_video

        episode = {k: np.stack([f[k] for f in frames]) for k in frames[0] if k != "proprio"}
        write_episode_video(job["video"], episode, caption=f"{job['task']} cfg {job['config_id']} "
                            f"{'success' if success else failure}")
    return result


def trace_row(step: int, tcp: np.ndarray, behind: np.ndarray, action: np.ndarray, progress: dict) -> dict:
    """One step of a rollout for --trace: the TCP (m), the controller's target minus the TCP (m: the lag a
    blocked move builds up; the arm presses with stiffness x lag), the gripper command, the task's progress;
    lengths written in mm."""
    return {"step": step, **{f"tcp_{a}_mm": round(float(v) * 1000, 2) for a, v in zip("xyz", tcp)},
            **{f"lag_{a}_mm": round(float(v) * 1000, 3) for a, v in zip("xyz", behind)},
            "gripper": round(float(action[schema.GRIPPER]), 3), **{k: round(float(v), 2) for k, v in progress.items()}}


def face_search(offsets: list, commands: list) -> dict:
    """Offsets (m, fixture plane) and the commanded sideways moves (m, world xy), one per control step at the
    face -> where the policy searched (median distance from lined up, and the median signed x and y: a plug
    searching on the next socket reads y ~ -40 mm), how far it slid there (mm), for how many steps, and the
    median sideways move it commanded a step (mm); {} for a task without pins."""
    if not offsets:
        return {}
    o = np.array(offsets)
    return {"face_offset_mm": round(float(np.median(np.linalg.norm(o, axis=1))) * 1000, 2),
            "face_offset_xy_mm": [round(float(v) * 1000, 2) for v in np.median(o, axis=0)],
            "face_path_mm": round(float(np.linalg.norm(np.diff(o, axis=0), axis=1).sum()) * 1000, 1),
            "face_steps": len(o),
            "face_command_mm": round(float(np.median(np.linalg.norm(commands, axis=1))) * 1000, 3)}


def touch_response(offset, commands: list) -> dict:
    """The pins' offset from their holes (m, fixture plane) when the held object first touched the fixture, and
    the sideways moves (m, world xy) commanded in the TOUCH_STEPS steps after -> how far off that touch came
    (mm) and the median component of those moves towards the holes (mm a step; negative: away): whether what
    the policy felt sent it on towards the holes or held it where it landed. (The plug and usb fixtures are
    never yawed, so the fixture plane's axes are the world's.) {} without a touch or for a task without pins."""
    if offset is None or not commands or np.linalg.norm(offset) == 0:
        return {}
    towards = -np.asarray(offset) / np.linalg.norm(offset)
    return {"touch_offset_mm": round(float(np.linalg.norm(offset)) * 1000, 2),
            "touch_toward_mm": round(float(np.median(np.asarray(commands) @ towards)) * 1000, 3)}


def configs_for(task_name: str, which: str, n: int, config_seed: int) -> list[tuple[int, dict]]:
    from sim.tasks import TASKS

    task = TASKS[task_name]()
    if which == "held-out":
        configs = task.held_out_configs()
        return list(enumerate(configs[:n]))
    rng = np.random.default_rng(RANDOM_CONFIG_SEED_BASE + config_seed)
    return [(i, task.sample_config(rng)) for i in range(n)]


def checkpoint_info(ckpt: Path) -> dict:
    """What a run's checkpoint says about itself: task, sensors, modalities, training seed."""
    import torch

    path = ckpt / "checkpoints" / "last.pt" if ckpt.is_dir() else ckpt
    if not path.exists():
        raise typer.BadParameter(f"no checkpoint at {path}; train one with train.py", param_hint="--ckpt")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # a truncated or foreign file
        raise typer.BadParameter(f"{path} is not a readable checkpoint: {e}", param_hint="--ckpt") from None
    run, config = state.get("run", {}), state.get("config", {})
    if "task" not in run or "modalities" not in config:
        raise typer.BadParameter(f"{path} lacks the run's task or modalities; was it written by train.py?",
                                 param_hint="--ckpt")
    return {"path": str(path), "run_dir": str(path.parent.parent), "task": run["task"],
            "sensors": tuple(run.get("sensors", ())), "modalities": list(config["modalities"]),
            "train_seed": run.get("seed", 0), "preset": config.get("preset"),
            "freeze_skin": bool(run.get("freeze_skin"))}


def result_name(variation=None, configs="held-out", config_seed=0, skin_instance=0, ablate_skin=False,
                ensemble_k=None) -> str:
    """The file name (no .json) under RUN/eval/ of an evaluation with these options."""
    return "-".join([variation or "in-domain", configs] + ([f"s{config_seed}"] if configs == "random" else [])
                    + [f"skin{skin_instance}"] + (["ablate-skin"] if ablate_skin else [])
                    + ([f"k{ensemble_k:g}"] if ensemble_k is not None else []))


@app.command()
def run(
    ckpt: Path = typer.Option(..., help="a run folder (uses checkpoints/last.pt) or a .pt file"),
    episodes: int = typer.Option(HELD_OUT, help=f"episodes (the held-out set has {HELD_OUT}; fewer are kept out of "
                                               "the tables)"),
    variation: str = typer.Option(None, help="a named task variation (Table II)"),
    configs: str = typer.Option("held-out", help=f"held-out (the fixed {HELD_OUT}) or random"),
    config_seed: int = typer.Option(0, help="with --configs random: which fresh draw"),
    skin_instance: int = typer.Option(None, help="simulated skin to evaluate with [default: 0; book: a new one, 1]"),
    workers: int = typer.Option(1, help="parallel rollout processes"),
    video: int = typer.Option(0, help="save the first K rollouts as mp4"),
    trace: int = typer.Option(0, help="save the first K rollouts step by step as csv (TCP, lag, gripper, progress)"),
    name: str = typer.Option(None, help="results file name under RUN/eval/ [default: from the options]"),
    max_steps: int = typer.Option(None, help="cap each episode at N control steps [default: the task's limit]"),
    ablate_skin: bool = typer.Option(False, help="feed a skin policy its reset reading at every step, to test "
                                                 "whether it uses touch (kept out of the tables)"),
    ensemble_k: float = typer.Option(None, help="temporal smoothing: weights exp(-k i), i = 0 the oldest chunk's "
                                     "word [default: the paper's k, visk.ENSEMBLE_K, which blends all ten nearly "
                                     "equally]; a negative k follows the newest (a diagnostic, kept out of the tables)"),
):
    info = checkpoint_info(ckpt)
    import visk
    from sim.tasks import TASKS

    task = info["task"]
    if variation is not None and variation not in TASKS[task].variations:
        raise typer.BadParameter(f"unknown variation {variation!r} for {task}; allowed: {', '.join(TASKS[task].variations)}",
                                 param_hint="--variation")
    if configs not in ("held-out", "random"):
        raise typer.BadParameter(f"unknown config set {configs!r}; allowed: held-out, random", param_hint="--configs")
    needs = {"skin"} if "skin" in info["modalities"] else {"digit"} if "digit" in info["modalities"] else set()
    if not needs <= set(info["sensors"]):
        raise typer.BadParameter(f"the policy reads {sorted(needs)} but was trained on a store with sensors "
                                 f"{list(info['sensors'])}", param_hint="--ckpt")
    if ablate_skin and "skin" not in info["modalities"]:
        raise typer.BadParameter("--ablate-skin needs a policy that reads the skin", param_hint="--ablate-skin")
    if episodes < 1 or workers < 1:
        raise typer.BadParameter("--episodes and --workers must be at least 1")
    if configs == "held-out" and episodes > HELD_OUT:
        raise typer.BadParameter(f"the held-out set has {HELD_OUT} configurations; use --configs random for more",
                                 param_hint="--episodes")
    skin_instance = NEW_SKIN_TASKS.get(task, 0) if skin_instance is None else skin_instance
    out_dir = Path(info["run_dir"]) / "eval"
    name = name or result_name(variation, configs, config_seed, skin_instance, ablate_skin, ensemble_k)
    jobs = [{"ckpt": info["path"], "task": task, "sensors": info["sensors"], "variation": variation,
             "skin_instance": skin_instance, "config_id": cid, "config": cfg,
             "max_steps": max_steps or TASKS[task].max_steps, "ablate_skin": ablate_skin, "ensemble_k": ensemble_k,
             "seed": int(np.random.SeedSequence([RANDOM_CONFIG_SEED_BASE, cid, config_seed]).generate_state(1)[0]),
             "video": str(out_dir / f"{name}-cfg{cid}.mp4") if i < video else None,
             "trace": str(out_dir / f"{name}-cfg{cid}-trace.csv") if i < trace else None}
            for i, (cid, cfg) in enumerate(configs_for(task, configs, episodes, config_seed))]
    results = []
    pool = mp.get_context("spawn").Pool(workers) if workers > 1 else None
    try:
        stream = pool.imap(rollout, jobs) if pool else map(rollout, jobs)
        bar = tqdm(stream, total=len(jobs), desc=f"eval {Path(info['run_dir']).name}", unit="ep")
        for r in bar:
            results.append(r)
            bar.set_postfix_str(f"success {sum(x['success'] for x in results)}/{len(results)}")
    finally:
        if pool:
            pool.terminate()
    summary = {"task": task, "tactile": tactile_of(info["modalities"]), "modalities": info["modalities"],
               "preset": info["preset"], "train_seed": info["train_seed"], "variation": variation, "configs": configs,
               "config_seed": config_seed if configs == "random" else None, "skin_instance": skin_instance,
               "max_steps": jobs[0]["max_steps"], "ablate_skin": ablate_skin, "freeze_skin": info["freeze_skin"],
               "ensemble_k": ensemble_k, "checkpoint": info["path"], "episodes": len(results), "successes": sum(r["success"] for r in results),
               "machine": visk.machine(), "results": results}
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = out_dir / f".{name}.json.tmp"
    tmp.write_text(json.dumps(summary, indent=1))
    tmp.replace(out_dir / f"{name}.json")
    face = [r for r in results if "face_offset_mm" in r]
    searched = (f"; at the face, median over episodes: {np.median([r['face_offset_mm'] for r in face]):.2f} mm "
                f"from lined up, slid {np.median([r['face_path_mm'] for r in face]):.0f} mm in "
                f"{np.median([r['face_steps'] for r in face]):.0f} steps, commanding "
                f"{np.median([r['face_command_mm'] for r in face]):.3f} mm a step sideways") if face else ""
    touched = [r["touch_toward_mm"] for r in results if "touch_toward_mm" in r]
    searched += (f"; after the first touch, {np.median(touched):+.3f} mm a step towards the holes"
                 if touched else "")
    lined_up = f", lined up in {sum(r['lined_up'] for r in results)}" if all("lined_up" in r for r in results) else ""
    print(f"{task} {','.join(info['modalities'])}: {summary['successes']}/{len(results)}{lined_up}{searched} "
          f"-> {out_dir / f'{name}.json'}")


# --- tables ----------------------------------------------------------------------------------
def load_results(paths) -> list[dict]:
    """Every eval JSON under the given run folders (or the JSON files themselves)."""
    found = []
    for p in map(Path, paths):
        files = [p] if p.suffix == ".json" else sorted((p / "eval").glob("*.json")) if p.is_dir() else []
        found += [json.loads(f.read_text()) for f in files]
    return found


def cell(values: list[float]) -> str:
    """Successes out of 10 over seeds: mean +- sample std (ddof 1); one seed has no spread to show."""
    if not values:
        return "-"
    if len(values) == 1:
        return f"{values[0]:.1f} (1 seed)"
    return f"{np.mean(values):.1f} +- {np.std(values, ddof=1):.1f}"


def out_of_10(r: dict) -> float:
    return 10.0 * r["successes"] / r["episodes"]


def diagnostic(r: dict) -> bool:
    """Never a table cell: a run that changed the policy's inputs or execution to test it, or one that left
    held-out configurations out (a still of the first one): a cell is successes out of all of them."""
    return (bool(r.get("ablate_skin")) or bool(r.get("freeze_skin")) or r.get("ensemble_k") is not None
            or (r.get("configs") == "held-out" and r.get("episodes", HELD_OUT) < HELD_OUT))


def table_one(results: list[dict]) -> tuple[str, dict]:
    """Markdown Table I (in-domain, held-out configurations) and the cell values behind it.

    Runs of different presets are never pooled: given several, each row names its preset.
    """
    cells: dict[tuple, list[float]] = {}
    base = {}  # row label -> the modalities the paper's row is looked up by
    mixed = len({r.get("preset") for r in results}) > 1
    for r in results:
        if r["variation"] is None and r["configs"] == "held-out" and not diagnostic(r):
            mods = ",".join(m for m in r["modalities"] if m not in ("skin", "digit"))
            label = f"{mods} [{r.get('preset')}]" if mixed else mods
            base[label] = mods
            cells.setdefault((r["tactile"], label, r["task"]), []).append(out_of_10(r))
    tasks = [t for t in schema.TASKS if any(k[2] == t for k in cells)]
    rows = sorted({k[:2] for k in cells}, key=lambda k: (TACTILE_ROWS.index(k[0]), k[1]))
    lines = ["| tactile | modalities | " + " | ".join(f"{t} (sim)" for t in tasks) + " | " +
             " | ".join(f"{t} (paper)" for t in tasks) + " |",
             "|---|---|" + "---|" * (2 * len(tasks))]
    for tactile, mods in rows:
        paper = PAPER_TABLE_I.get((tactile, base[mods]))
        sim = [cell(cells.get((tactile, mods, t), [])) for t in tasks]
        ref = [(f"{paper[schema.TASKS.index(t)][0]:.1f} +- {paper[schema.TASKS.index(t)][1]:.1f}"
                if paper and paper[schema.TASKS.index(t)] else "-") for t in tasks]
        lines.append(f"| {tactile} | {mods} | " + " | ".join(sim) + " | " + " | ".join(ref) + " |")
    return "\n".join(lines), cells


def table_two(results: list[dict]) -> str:
    """Table II: each row of policies evaluated on variations, in-domain and on each variation, the vision-only
    policies against the skin ones of the same modalities (mean over seeds), the paper's numbers beside."""
    cells: dict[tuple, list[float]] = {}
    for r in results:
        if r["configs"] == "held-out" and not diagnostic(r) and r["tactile"] != "digit":
            mods = ",".join(m for m in r["modalities"] if m != "skin")
            cells.setdefault((r["task"], mods, r["variation"] or "in-domain", r["tactile"]), []).append(out_of_10(r))
    rows = {k[:2] for k in cells if k[2] != "in-domain"}
    if not rows:
        return ""
    lines = ["| task | modalities | variation | vision-only | ViSk | vision-only (paper) | ViSk (paper) |",
             "|---|---|---|---|---|---|---|"]
    for task, mods in sorted(rows, key=lambda k: (schema.TASKS.index(k[0]), k[1])):
        paper = PAPER_TABLE_II[task]
        found = {k[2] for k in cells if k[:2] == (task, mods)}
        for var in [v for v in paper if v in found] + sorted(found - set(paper)):
            ref = [f"{n}/10" for n in paper[var]] if var in paper else ["-", "-"]
            lines.append(f"| {task} | {mods} | {var} | {cell(cells.get((task, mods, var, 'none'), []))} | "
                         f"{cell(cells.get((task, mods, var, 'skin'), []))} | {ref[0]} | {ref[1]} |")
    return "\n".join(lines)


def how_run(r: dict) -> str:
    """What a result changed from a plain held-out evaluation, in words ("" for none)."""
    notes = [f"variation {r['variation']}" if r["variation"] else "",
             f"random configs s{r['config_seed']}" if r["configs"] == "random" else "",
             f"{r['episodes']} of the {HELD_OUT} held out" if r["configs"] == "held-out" and r["episodes"] < HELD_OUT
             else "",
             "trained on a frozen skin" if r.get("freeze_skin") else "",
             "skin frozen at test" if r.get("ablate_skin") else "",
             f"ensemble k {r['ensemble_k']:g}" if r.get("ensemble_k") is not None else ""]
    return ", ".join(n for n in notes if n)


def table_runs(results: list[dict]) -> str:
    """One row per evaluation of a task with holes or a slot: how often its rollouts lined up with them at the
    face (within the success check's tolerance at some step) against how often they pushed home, and where
    and how far they searched.

    The paper's mechanism, touch turning an arrival into an insertion, shows as the successes per lined-up
    rollout; where a row arrives is the median closest_mm.
    """
    def median(rows, key, digits=2):
        values = [x[key] for x in rows if x.get(key) is not None]
        return f"{np.median(values):.{digits}f}" if values else "-"

    lines = ["| task | modalities | preset | seed | run as | successes | lined up | median closest_mm | "
             "median face_offset_mm | median face_path_mm | median face_command_mm | median touch_toward_mm |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    key = lambda r: (schema.TASKS.index(r["task"]), r["modalities"], r.get("preset") or "", r["train_seed"],
                     how_run(r))
    for r in sorted((r for r in results if any(x.get("closest_mm") is not None for x in r["results"])), key=key):
        rows = r["results"]
        lined_up = f"{sum(x['lined_up'] for x in rows)}/{len(rows)}" if all("lined_up" in x for x in rows) else "-"
        lines.append(f"| {r['task']} | {','.join(r['modalities'])} | {r.get('preset')} | {r['train_seed']} | "
                     f"{how_run(r) or '-'} | {r['successes']}/{r['episodes']} | {lined_up} | "
                     f"{median(rows, 'closest_mm')} | {median(rows, 'face_offset_mm')} | {median(rows, 'face_path_mm')} | "
                     f"{median(rows, 'face_command_mm', 3)} | {median(rows, 'touch_toward_mm', 3)} |")
    return "\n".join(lines) if len(lines) > 2 else ""


def bar_heights(vals: list[list[float]]) -> np.ndarray:
    """Each cell's mean over seeds; NaN where a cell was never run (the table's "-"), so no bar says 0 for it."""
    return np.array([np.mean(v) if v else np.nan for v in vals])


def bar_chart(cells: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = sorted({k[:2] for k in cells}, key=lambda k: (TACTILE_ROWS.index(k[0]), k[1]))
    tasks = [t for t in schema.TASKS if any(k[2] == t for k in cells)]
    fig, ax = plt.subplots(figsize=(1 + 1.8 * len(tasks), 3.5))
    width = 0.8 / max(len(rows), 1)
    for i, (tactile, mods) in enumerate(rows):
        vals = [cells.get((tactile, mods, t), []) for t in tasks]
        x = np.arange(len(tasks)) + i * width
        means = bar_heights(vals)
        ax.bar(x, np.nan_to_num(means), width, label=f"{tactile}: {mods}")
        for j in np.flatnonzero(means == 0):  # a measured 0 has no bar to see: say it, as the table's "0.0"
            ax.text(x[j], 0.1, "0", ha="center", fontsize=6)
        spread = [j for j, v in enumerate(vals) if len(v) > 1]  # as in cell(): one seed measures no spread
        ax.errorbar(x[spread], means[spread], yerr=[np.std(vals[j], ddof=1) for j in spread],
                    fmt="none", ecolor="black", capsize=2)
    ax.set_xticks(np.arange(len(tasks)) + width * (len(rows) - 1) / 2, tasks)
    ax.set_ylabel("successes / 10 (held-out)")
    ax.set_ylim(0, 10)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1))  # beside the axes: never over a bar
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


@app.command()
def table(runs: list[Path] = typer.Argument(..., help="run folders (their eval/*.json) or result JSON files"),
          plot: Path | None = typer.Option(None, help="also draw the bar chart to this PNG")):
    results = load_results(runs)
    if not results:
        raise typer.BadParameter("no evaluation results found; run `evaluate.py run` first", param_hint="RUNS")
    text, cells = table_one(results)
    if cells and plot:  # drawn first: tables piped into `head` end the process at the first print past it
        bar_chart(cells, plot)
    print(text)
    two = table_two(results)
    if two:
        print("\n" + two)
    runs_text = table_runs(results)
    if runs_text:
        print("\nWhere each evaluation's rollouts went (lined up: in line with the holes or slot at the face at some step)\n"
              + runs_text)
    if cells and plot:
        print(f"\nbar chart: {plot}")


@app.command("compare-sensors")
def compare_sensors(task: str = typer.Option(..., help="plug or usb"),
                    runs: list[Path] = typer.Argument(..., help="run folders of AnySkin and DIGIT policies")):
    """AnySkin vs DIGIT on one task: each DIGIT variant (raw, minus first frame), and the better."""
    if task not in ("plug", "usb"):
        raise typer.BadParameter(f"the paper compares sensors on plug and usb, not {task!r}", param_hint="--task")
    import torch

    groups: dict[str, list[float]] = {}
    for r in load_results(runs):
        if r["task"] != task or r["variation"] is not None or r["configs"] != "held-out" or r["tactile"] == "none" \
                or diagnostic(r):
            continue
        label = "AnySkin"
        if r["tactile"] == "digit":
            mode = torch.load(r["checkpoint"], map_location="cpu", weights_only=True)["config"]["digit_mode"]
            label = f"DIGIT ({'raw' if mode == 'raw' else 'minus first frame'})"
        mods = ",".join(m for m in r["modalities"] if m not in ("skin", "digit"))
        groups.setdefault(f"{label}, {mods}", []).append(out_of_10(r))
    if not groups:
        raise typer.BadParameter(f"no AnySkin or DIGIT results for {task}", param_hint="RUNS")
    print(f"| {task}: sensor, modalities | successes / 10 |\n|---|---|")
    for label in sorted(groups):
        print(f"| {label} | {cell(groups[label])} |")
    for mods in sorted({k.split(", ", 1)[1] for k in groups}):
        skin = groups.get(f"AnySkin, {mods}")
        digit = [np.mean(v) for k, v in groups.items() if k.startswith("DIGIT") and k.endswith(f", {mods}")]
        if skin and digit:
            best = max(digit)
            gain = f"{(np.mean(skin) - best) / best:+.0%}" if best > 0 else "n/a (best DIGIT is 0)"
            print(f"{mods}: AnySkin {np.mean(skin):.1f} vs best DIGIT {best:.1f}: {gain}")


# --- the whole chain ---------------------------------------------------------------------------
QUICK_SCOPE = {"tasks": ["plug"], "rows": ["cam,wrist", "cam,wrist,skin"], "seeds": 1, "preset": "quick"}
FULL_ROWS = [f"{m}{t}" for t in ("", ",skin") for m in ("cam", "cam,proprio", "cam,wrist", "cam,wrist,proprio")]
DIGIT_ROWS = ["cam,digit", "cam,wrist,digit"]


def stage(cmd: list[str], label: str) -> None:
    print(f"\n=== {label}\n$ {' '.join(cmd)}", flush=True)
    tic = time.time()
    proc = subprocess.Popen([sys.executable, *cmd])
    try:
        code = proc.wait()
    except KeyboardInterrupt:  # Ctrl-C reached the stage too; a SIGTERM sent to reproduce alone did not
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.terminate()  # the stage stops as on Ctrl-C, keeping what it finished
            proc.wait()
        print(f"interrupted ({label}); rerun reproduce to resume: finished stages are skipped", file=sys.stderr)
        raise typer.Exit(130)
    if code:
        print(f"stage failed ({label}); fix it and rerun reproduce: finished stages are skipped", file=sys.stderr)
        raise typer.Exit(code)
    print(f"--- {label}: {time.time() - tic:.0f} s", flush=True)


@app.command()
def reproduce(
    quick: bool = typer.Option(False, help="the README's main job: plug, cam+wrist vs cam+wrist+skin, one seed, quick preset"),
    tasks: str = typer.Option(None, help="comma list of tasks [default: all four; quick: plug]"),
    rows: str = typer.Option(None, help="semicolon list of modality rows, e.g. 'cam,wrist;cam,wrist,skin'"),
    seeds: int = typer.Option(None, help="training seeds per row [default 3; quick 1]"),
    preset: str = typer.Option(None, help="model preset [default paper; quick: quick]"),
    workers: int = typer.Option(2, help="processes for recording and evaluation"),
    root: Path = typer.Option(Path("outputs/reproduce"), help="where demos, runs and tables go; the table and "
                                    "its chart cover every run evaluated under it"),
    variations: bool = typer.Option(False, help="also evaluate every run on each of its task's variations "
                                    "(Table II); narrow the rows with --rows, e.g. 'cam,wrist;cam,wrist,skin'"),
):
    """record -> train -> evaluate -> table for a scope; rerun to resume (finished stages are skipped)."""
    scope = dict(QUICK_SCOPE) if quick else {"tasks": list(schema.TASKS), "rows": FULL_ROWS, "seeds": 3, "preset": "paper"}
    if tasks:
        try:
            scope["tasks"] = schema.parse_tasks(tasks)
        except ValueError as e:
            raise typer.BadParameter(str(e), param_hint="--tasks") from None
    if rows:
        scope["rows"] = [r.strip() for r in rows.split(";") if r.strip()]
    scope["seeds"] = seeds or scope["seeds"]
    scope["preset"] = preset or scope["preset"]
    for r in scope["rows"]:
        try:
            schema.parse_modalities(r)
        except ValueError as e:
            raise typer.BadParameter(f"row {r!r}: {e}", param_hint="--rows")
    from sim.tasks import TASKS

    tic = time.time()
    for task in scope["tasks"]:
        task_rows = scope["rows"] + (DIGIT_ROWS if not quick and not rows and task in ("plug", "usb") else [])
        skin = NEW_SKIN_TASKS.get(task, 0)
        for sensor in sorted({"digit" if "digit" in r else "skin" for r in task_rows}):
            store = root / "demos" / f"{task}{'-digit' if sensor == 'digit' else ''}.zarr"
            stage(["record.py", "--task", task, "--sensors", sensor, "--out", str(store), "--workers", str(workers)]
                  + (["--quick"] if quick else []) + (["--resume"] if store.exists() else []), f"record {store.name}")
        for seed in range(scope["seeds"]):  # seed by seed: stopped early, it leaves whole pairs of rows
            for r in task_rows:
                mods = schema.parse_modalities(r)
                store = root / "demos" / f"{task}{'-digit' if 'digit' in mods else ''}.zarr"
                run_dir = root / "runs" / f"{task}_{'-'.join(mods)}_{scope['preset']}_s{seed}"
                if not (run_dir / "eval" / f"{result_name(skin_instance=skin)}.json").exists():
                    # (evaluated means trained too: a finished run does not even reload its demos)
                    stage(["train.py", "--data", str(store), "--modalities", ",".join(mods), "--preset",
                           scope["preset"], "--seed", str(seed), "--out", str(run_dir)]
                          + (["--resume"] if run_dir.exists() else []), f"train {run_dir.name}")
                    stage(["evaluate.py", "run", "--ckpt", str(run_dir), "--workers", str(workers)],
                          f"evaluate {run_dir.name}")
                for v in TASKS[task].variations if variations else ():
                    if not (run_dir / "eval" / f"{result_name(v, skin_instance=skin)}.json").exists():
                        stage(["evaluate.py", "run", "--ckpt", str(run_dir), "--variation", v, "--workers",
                               str(workers)], f"evaluate {run_dir.name} on {v}")
    # The table covers every run under root, not only this call's: a study run in pieces (a task or a row at a
    # time) keeps one table and chart.
    evaluated = sorted(d for d in (root / "runs").glob("*") if any((d / "eval").glob("*.json")))
    stage(["evaluate.py", "table", *map(str, evaluated), "--plot", str(root / "table1.png")], "table")
    print(f"reproduce finished in {(time.time() - tic) / 60:.1f} min; outputs under {root}")


if __name__ == "__main__":
    # A scheduler's SIGTERM stops a run as Ctrl-C does: the rollout workers and a running stage are stopped.
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    app()
