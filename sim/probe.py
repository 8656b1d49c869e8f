"""Does the skin feel contact? `python -m sim.probe --task plug [--episodes N] [--seed S]`.

Records expert episodes with the skin on, labels every 10 Hz step from ground truth: 'pressed' when the held
object touches anything but the robot with some force (sum of contact normal forces > PRESSED_N), else
'free'. Then fits one simple probe, a class-balanced logistic regression in numpy, on
  - the baselined skin reading (the step's mean reading minus the median of the episode's first 5 readings),
  - proprioception alone (the 7-d proprio vector),
on the first episodes and prints its balanced accuracy on the last ones (held out by episode). As
information it does the same for each expert phase against all other steps (inserted, swiping, pivoting...),
and prints how big the skin change is in free motion compared with contact.
"""
from __future__ import annotations

import argparse

import numpy as np
import pybullet as p

from schema import TASKS
from sim.env import make_env
from sim.experts import make_expert

PRESSED_N = 2.0  # N of contact normal force between the held object and the world: pressed (a graze is free)
HELD_OUT = 1 / 3  # this fraction of the episodes (the last ones) is the test set
# BASELINE: the median of the first 5 readings of the first control step, not of the reset observation. The
# reset snapshot feeds the skin model one copy of the pad contacts, a control step two or three copies per
# 10 ms interval at a half or a third of the force, and the model is not linear in that split: holding still,
# the same grasp reads ~285 uT (two copies) or ~425 uT (three) away from the reset reading.


def held_body(task) -> int:
    """The body the probe watches: the object in the hand, or for the book task the target book."""
    scene = task.scene
    if hasattr(scene, "held"):
        return scene.held
    if hasattr(scene, "books"):
        return scene.books[scene.target]
    raise ValueError(f"task {task.name!r}: its scene has no held object or target book to watch")


def pressed(world, body: int) -> bool:
    """Ground truth: the body pushes on something that is not the robot."""
    pts = p.getContactPoints(bodyA=body, physicsClientId=world.client)
    return sum(c[9] for c in pts if c[2] != world.body) > PRESSED_N


def record(task: str, episodes: int, seed: int) -> list[dict]:
    """Expert episodes with the skin on: per step the baselined skin, proprio, label and expert phase."""
    env = make_env(task, sensors=("skin",), camera_hz=0)
    out = []
    for i in range(episodes):
        config = env.task.sample_config(np.random.default_rng(seed + i))
        obs, info = env.reset(config=config, seed=seed + i)
        expert = make_expert(env, seed=seed + i)
        expert.reset(obs, info)
        body = held_body(env.task)
        baseline = None
        rows = {"skin": [], "proprio": [], "pressed": [], "phase": []}
        done = False
        while not done:
            action = expert.act(obs)
            phase = expert.phase
            obs, _, terminated, truncated, step_info = env.step(action)
            done = terminated or truncated
            if baseline is None:  # see BASELINE
                baseline = np.median(obs["skin"][:5], axis=0)
            rows["skin"].append(obs["skin"].mean(0) - baseline)
            rows["proprio"].append(obs["proprio"])
            rows["pressed"].append(pressed(env.world, body))
            rows["phase"].append(phase)
        ep = {k: np.array(v) for k, v in rows.items()}
        ep["success"] = bool(step_info["success"])
        out.append(ep)
        print(f"episode {i}: {len(ep['phase'])} steps, {ep['pressed'].mean():.0%} pressed, "
              f"{'ok' if ep['success'] else 'failed'}", flush=True)
    env.close()
    return out


def fit_logistic(x: np.ndarray, y: np.ndarray, steps: int = 500, lr: float = 0.5, l2: float = 1e-3):
    """Class-balanced logistic regression by gradient descent on standardised features; returns predict(x)."""
    mu, sd = x.mean(0), x.std(0) + 1e-9
    z = (x - mu) / sd
    pos = max(y.mean(), 1e-9)
    weight = np.where(y, 0.5 / pos, 0.5 / max(1 - pos, 1e-9))  # each class carries half the loss
    w, b = np.zeros(x.shape[1]), 0.0
    for _ in range(steps):
        prob = 1 / (1 + np.exp(-(z @ w + b)))
        g = weight * (prob - y) / len(y)
        w -= lr * (z.T @ g + l2 * w)
        b -= lr * g.sum()
    return lambda x_new: ((x_new - mu) / sd) @ w + b > 0


def balanced_accuracy(y: np.ndarray, pred: np.ndarray) -> float:
    """Mean of the true-positive and true-negative rates; nan if the test set holds one class only."""
    if y.all() or not y.any():
        return float("nan")
    return 0.5 * (pred[y].mean() + (~pred[~y]).mean())


def probe(train: list[dict], test: list[dict], feature: str, label) -> float:
    x_tr = np.concatenate([e[feature] for e in train])
    y_tr = np.concatenate([label(e) for e in train])
    y_te = np.concatenate([label(e) for e in test])
    if y_tr.all() or not y_tr.any():
        return float("nan")
    predict = fit_logistic(x_tr, y_tr)
    return balanced_accuracy(y_te, predict(np.concatenate([e[feature] for e in test])))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--task", required=True, choices=TASKS)
    ap.add_argument("--episodes", type=int, default=6)
    ap.add_argument("--seed", type=int, default=1000)
    args = ap.parse_args(argv)
    if args.episodes < 2:
        raise SystemExit(f"--episodes must be >= 2 (some to fit, some held out), got {args.episodes}")
    eps = record(args.task, args.episodes, args.seed)
    n_test = max(1, int(round(len(eps) * HELD_OUT)))
    train, test = eps[:-n_test], eps[-n_test:]
    print(f"fit on {len(train)} episodes, tested on {n_test} held-out episodes")

    def fmt(v: float) -> str:
        return "  n/a" if np.isnan(v) else f"{v:5.1%}"

    is_pressed = lambda e: e["pressed"]  # noqa: E731
    print(f"free vs pressed: balanced accuracy skin {fmt(probe(train, test, 'skin', is_pressed))}, "
          f"proprio {fmt(probe(train, test, 'proprio', is_pressed))}")
    phases = list(dict.fromkeys(ph for e in eps for ph in e["phase"]))
    for phase in phases[1:]:  # the first phase (free approach) is what the later ones are told apart from
        is_phase = lambda e, ph=phase: e["phase"] == ph  # noqa: E731
        print(f"phase {phase:9s} vs rest: skin {fmt(probe(train, test, 'skin', is_phase))}, "
              f"proprio {fmt(probe(train, test, 'proprio', is_phase))}")
    change = np.concatenate([np.linalg.norm(e["skin"], axis=1) for e in eps])
    lab = np.concatenate([e["pressed"] for e in eps])
    for name, sel in (("free", ~lab), ("pressed", lab)):
        if sel.any():
            c = change[sel]
            print(f"skin change |reading - baseline| (uT), {name:7s}: median {np.median(c):6.1f}, "
                  f"95th pct {np.percentile(c, 95):6.1f}, max {c.max():6.1f}  ({sel.sum()} steps)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
