"""Does a trained policy make its demos' moves when shown their observations (open loop)?

    python -m bench.replay --ckpt runs/plug_cam-wrist-skin_quick_s0 [--ckpt RUN ...] [--split train]

A rollout that fails mixes two causes: the policy cannot fit what the expert did (where the expert's next
move is not a function of what one step shows, an MSE policy learns the average move, which is no move),
or it fits the demos and drifts off their states in closed loop. Replaying the demos tells them apart.
Every step of the run's validation (or training) episodes goes through `visk.Runner` as in a rollout (skin
baseline from the episode's first readings, the action chunk, the temporal ensemble), and the move it
would execute is compared with the expert's, per phase of the episode:

    approach  before the skin first feels a touch (a reading more than TOUCH_UT from its baseline)
    face      from the touch while the hand stays within FACE_MM of the height it touched at: the search
    home      after the last step at that height: the push home
    start     the approach's steps before the hand has moved STILL_MM from its start: where only the
              scene says which way to go (the hand's own place does not yet)
    drag      book: from the touch to the gripper's first opening: the press and the pivoting drag
    grasp     book: after it: open, reach round the tilted book, close, pull it out

For each phase: the expert's and the policy's median lateral speed (mm per step; the policy's also from
its newest chunk alone, without the ensemble), how well their lateral moves agree in direction (mean
cosine over the steps where the expert moves), the R^2 of the lateral move, how much of the expert's
previous lateral move each carries on with (follow-on: a slide goes on the way it went, so at the face
the expert's is well above 0; a policy far below it averages the slides away), and both median
vertical moves (mm per step: pressing on the face holds still, pushing home goes down; the arm's
target integrates a policy's dz, so a small steady dz at the face presses to the arm's force cap). Plug and
usb: approach, face, home and start; book (no face to search): approach, start, drag and grasp. The phases
are read from the store's skin, which every AnySkin recording holds whatever the policy reads.
"""
import sys
from pathlib import Path

import numpy as np
import torch
import typer
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import evaluate  # noqa: E402
import schema  # noqa: E402
import visk  # noqa: E402
from data.store import EpisodeStore, StoreError  # noqa: E402

FACE_TASKS = ("plug", "usb")
TASKS = (*FACE_TASKS, "book")
TOUCH_UT = 40.0  # free approach 6-16 uT from baseline, pressed on the face 20-230 (usb demos, seed 0)
FACE_MM = 1.0  # the hand's height wavers ~1 mm at the face (a catch, a push that stalls); home is deeper
MOVING_MM = 0.3  # a lateral move per step below this has no direction worth comparing
PHASES = ("approach", "face", "home")
STILL_MM = 10.0  # the hand this near its start has not yet shown, by where it is, which way it goes


def phases(skin: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Per step 0 approach, 1 face, 2 home, from the store's skin windows (T, W, 15) uT and the TCP z (T,) m."""
    change = np.abs(skin - visk.skin_baseline(skin.reshape(-1, schema.SKIN_DIM))).max(axis=(1, 2))
    label = np.zeros(len(z), np.int64)
    touched = np.flatnonzero(change > TOUCH_UT)
    if not len(touched):
        return label
    start = touched[0]
    at_face = np.flatnonzero(z[start:] >= z[start] - FACE_MM / 1000)
    end = start + at_face[-1] + 1
    label[start:end], label[end:] = 1, 2
    return label


def agreement(expert: np.ndarray, policy: np.ndarray) -> dict:
    """Lateral moves (N, 2), m per step, of the expert and the policy -> speeds (mm per step), mean direction
    cosine where the expert moves, and R^2 of the policy's move against the expert's."""
    e, p = expert * 1000, policy * 1000
    speed_e, speed_p = np.linalg.norm(e, axis=1), np.linalg.norm(p, axis=1)
    moving = speed_e > MOVING_MM
    cosine = (e * p).sum(1)[moving] / (speed_e[moving] * np.maximum(speed_p[moving], 1e-9))
    spread = ((e - e.mean(0)) ** 2).sum()
    return {"steps": len(e), "expert_mm": float(np.median(speed_e)), "policy_mm": float(np.median(speed_p)),
            "cosine": float(cosine.mean()) if moving.any() else float("nan"),
            "r2": float(1 - ((p - e) ** 2).sum() / spread) if spread > 0 else float("nan")}


def follow_on(previous: np.ndarray, moves: np.ndarray) -> float:
    """Least-squares slope b of moves ~ b * previous over lateral moves (N, 2): 1 carries the last move on
    unchanged, 0 ignores it, < 0 turns back."""
    energy = (previous ** 2).sum()
    return float((moves * previous).sum() / energy) if energy > 0 else float("nan")


def replay(runner: visk.Runner, episode: dict) -> tuple[np.ndarray, np.ndarray]:
    """One stored episode through the runner -> (executed moves, newest chunks' first moves), (T, ACTION_DIM)."""
    runner.reset(episode[schema.SKIN][0] if schema.SKIN in episode else None)
    executed, newest = [], []
    for t in range(len(episode["action"])):
        chunk = runner.chunk(evaluate.latest({k: episode[k][t] for k in runner.keys}))
        newest.append(chunk[0])
        executed.append(runner.ensemble(chunk))
    return np.array(executed), np.array(newest)


def open_skin_store(path, param_hint: str) -> EpisodeStore:
    """A store whose skin readings show where the face is, or a usage error that says why not."""
    try:
        store = EpisodeStore.open(path, mode="r")
    except StoreError as e:
        raise typer.BadParameter(str(e), param_hint=param_hint) from None
    if schema.SKIN not in store.keys:
        raise typer.BadParameter(f"{path} holds no skin readings to find the face by", param_hint=param_hint)
    return store


def main(ckpt: list[Path] = typer.Option(..., help="run folders or checkpoints of plug, usb or book policies"),
         split: str = typer.Option("val", help="the run's validation episodes (val) or its training ones (train)")):
    if split not in ("val", "train"):
        raise typer.BadParameter(f"unknown split {split!r}; allowed: val, train", param_hint="--split")
    print("| run | phase | steps | expert mm/step | policy mm/step | newest chunk mm/step | direction cosine | R^2 "
          "| expert follow-on | policy follow-on | expert dz mm/step | policy dz mm/step |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|---|")
    for path in ckpt:
        info = evaluate.checkpoint_info(path)
        if info["task"] not in TASKS:
            raise typer.BadParameter(f"{path}: task {info['task']!r} has no approach to a touch to replay; "
                                     f"allowed: {', '.join(TASKS)}", param_hint="--ckpt")
        shown = (*PHASES, "start") if info["task"] in FACE_TASKS else ("approach", "start", "drag", "grasp")
        run = torch.load(info["path"], map_location="cpu", weights_only=True)["run"]
        runner = visk.Runner(info["path"])
        rows = {name: ([], [], [], []) for name in shown}  # expert, executed, newest, expert's previous moves
        for data, ids in zip(run["data"], run[f"{split}_episodes"]):
            store = open_skin_store(data, "--ckpt")
            for i in tqdm(ids, desc=f"replay {Path(info['run_dir']).name}", leave=False):
                episode = store.episode(int(i), keys=sorted({"action", "proprio", schema.SKIN, *runner.keys}))
                executed, newest = replay(runner, episode)
                label = phases(episode[schema.SKIN], episode["proprio"][:, 2])
                hand = episode["proprio"][:, :3]
                masks = {name: label == k for k, name in enumerate(PHASES)}
                masks["start"] = masks["approach"] & (np.linalg.norm(hand - hand[0], axis=1) * 1000 < STILL_MM)
                gripper = episode["action"][:, schema.GRIPPER]
                opened = np.flatnonzero(gripper != gripper[0])
                masks["drag"] = (label > 0) & (np.arange(len(label)) < (opened[0] if len(opened) else len(label)))
                masks["grasp"] = (label > 0) & ~masks["drag"]
                previous = np.concatenate([np.zeros_like(episode["action"][:1]), episode["action"][:-1]])
                for name in shown:
                    for moves, source in zip(rows[name], (episode["action"], executed, newest, previous)):
                        moves.append(source[masks[name], :3])
        for name, (expert, executed, newest, previous) in rows.items():
            expert, executed, newest, previous = (np.concatenate(m) for m in (expert, executed, newest, previous))
            if not len(expert):
                continue
            a, fresh = agreement(expert[:, :2], executed[:, :2]), agreement(expert[:, :2], newest[:, :2])
            cells = [a["expert_mm"], a["policy_mm"], fresh["policy_mm"], a["cosine"], a["r2"],
                     follow_on(previous[:, :2], expert[:, :2]), follow_on(previous[:, :2], executed[:, :2]),
                     1000 * np.median(expert[:, 2]), 1000 * np.median(executed[:, 2])]
            print(f"| {Path(info['run_dir']).name} | {name} | {a['steps']} | "
                  + " | ".join("-" if np.isnan(v) else f"{v:.2f}" for v in cells) + " |")


if __name__ == "__main__":
    typer.run(main)
