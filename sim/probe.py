"""Does the skin feel contact? `python -m sim.probe --task plug [--episodes N] [--seed S] [--held-press N]`.

Records expert episodes with the skin on and fits one simple probe, a class-balanced logistic regression in
numpy (features standardised on the fit episodes), on the first episodes; it prints the balanced accuracy on
the last ones (held out by episode), once on the skin and once on proprioception alone (the proprio vector).

Labels, per 10 Hz control step, from ground truth: the held object's contact normal force with anything but
the robot (book: the hand's force on the target book, see pressing_force), AVERAGED over the step's physics
steps (one physics step's force chatters: a card sliding in its slot reads 0, 3, 0, 3 N on successive steps
while it rubs the wall all along):
  - 'pressed': mean force > PRESSED_N;
  - 'free': mean force < TOUCH_N (at most a brushing touch);
  - in between: a light touch, neither free nor pressed; left out of fitting and scoring (the count is
    printed). These are the steps where the 2 N boundary is decided by solver noise, not by the skin.

Skin features, per step: the step's mean reading (its 10 readings span the same 100 ms the force is averaged
over) minus the episode's BASELINE: the 15 signed values and, per chip, log(1 + |change|): contact changes
span 10 uT (noise) to a few hundred uT, and a linear model on the signed values alone cannot say "large in
any direction" (shear turns with the drag direction during a search). And per chip log(1 + |range|) of the
step's 10 readings: a held object rubbing on something shakes the reading within 100 ms, one carried free
does not, and a pinch's shear that a contact left locked in reads as a steady change, not as a shaking one.

As information it also probes each expert phase against all other steps (inserted, swiping, pivoting...), and
prints how big the skin change is in free steps and in pressed ones. For plug and usb it probes which way the
hole is (the sign of the pins' offset from their holes, along each fixture axis) on the steps where the pins
are pressed partly below the face, on a chamfer's slope or tipped into a hole's edge: what touch must tell a
policy that vision has brought to within a few millimetres. The expert slides down a slope as it gives (its
command follows the hand), which unloads the pads; --held-press N probes the state a policy that holds still
ends in instead: N trials of the no-touch expert lowering the pins onto the face 0.8-4.5 mm off along one
fixture axis (up to 0.4 mm along the other) and pressing in place, 9 s from the start pose; which way the
hole is along that axis, from the last step's mean skin reading (raw: a policy has no baseline) and from
proprioception, scored leave-one-trial-out on the trials whose pins rest on a slope.
"""
from __future__ import annotations

import argparse

import numpy as np
import pybullet as p

from schema import SKIN_CHIPS
from sim.env import make_env
from sim.experts import make_expert
from sim.tasks import TASKS
from sim.tasks.geom import CHAMFER_SLOPE, MM, rot, yaw_quat

PRESSED_N = 2.0  # N, mean pressing force (pressing_force) over a control step: pressed
TOUCH_N = 0.5  # N, below this the object is free; between the two a light touch, left out
# m: a held press's aim off the holes, from PRESS_MIN out to the task's lead-in, and across its axis
PRESS_MIN, PRESS_ACROSS = 0.8 * MM, 0.4 * MM
LEAD_IN_TASKS = tuple(name for name, task in TASKS.items() if hasattr(task, "lead_in"))  # plug, usb
PRESS_STEPS = 90  # 9 s from the start pose: over the aim, lowered, pressed in place for about 5 s
HELD_OUT = 1 / 3  # this fraction of the episodes (the last ones) is the test set
# BASELINE: the median of the readings of the second control step: not of the reset observation (the reset
# snapshot feeds the skin model one copy of the pad contacts, a control step two or three copies per 10 ms
# interval at a half or a third of the force, and the model is not linear in that split: holding still, the
# same grasp reads ~285 uT (two copies) or ~425 uT (three) away from the reset reading), and not of the first
# step: the grasp settles while the arm starts to move, by 5-15 uT in most episodes but by 535 uT in one (usb,
# seed 3007), and then reads steady through the free approach.


def dipped(task: str) -> tuple[float, float]:
    """m: pins pressed this deep below the face (plug, usb) are on a lead-in's slope (it drops lead_in *
    CHAMFER_SLOPE) or tipped into a hole's edge."""
    return 0.05 * MM, TASKS[task].lead_in * CHAMFER_SLOPE + 0.5 * MM


def pressing_force(world, task) -> float:
    """Ground truth (N): the held object's normal force on anything that is not the robot; the book task has
    no held object until the grasp (and its book always stands on the rack), so there it is the hand's normal
    force on the target book."""
    scene = task.scene
    if hasattr(scene, "held"):
        pts = p.getContactPoints(bodyA=scene.held, physicsClientId=world.client)
        return float(sum(c[9] for c in pts if c[2] != world.body))
    if hasattr(scene, "books"):
        pts = p.getContactPoints(bodyA=scene.books[scene.target], bodyB=world.body, physicsClientId=world.client)
        return float(sum(c[9] for c in pts))
    raise ValueError(f"task {task.name!r}: its scene has no held object or target book to watch")


def labels(force: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-step mean force (N) -> (pressed, scored): pressed above PRESSED_N; light touches are not scored."""
    force = np.asarray(force, dtype=float)
    pressed = force > PRESSED_N
    return pressed, pressed | (force < TOUCH_N)


def skin_features(skin: np.ndarray, baseline: np.ndarray) -> np.ndarray:
    """(T, 10, 15) skin windows -> (T, 25): the mean change from baseline, signed; per chip log(1 + |change|) and
    log(1 + |max - min|) over the window."""
    change = skin.mean(1) - baseline
    per_chip = (len(skin), len(SKIN_CHIPS), -1)
    size = np.linalg.norm(change.reshape(per_chip), axis=2)
    shake = np.linalg.norm((skin.max(1) - skin.min(1)).reshape(per_chip), axis=2)
    return np.hstack([change, np.log1p(size), np.log1p(shake)])


def record(task: str, episodes: int, seed: int) -> list[dict]:
    """Expert episodes with the skin on: per step the skin features, proprio, mean world force and phase."""
    env = make_env(task, sensors=("skin",), camera_hz=0)
    out = []
    for i in range(episodes):
        config = env.task.sample_config(np.random.default_rng(seed + i))
        obs, info = env.reset(config=config, seed=seed + i)
        expert = make_expert(env, seed=seed + i)
        expert.reset(obs, info)
        forces = []  # this control step's physics steps
        env.world.add_step_callback(lambda world: forces.append(pressing_force(world, env.task)))
        rows = {"skin": [], "proprio": [], "force": [], "phase": [], "offset": [], "depth": []}
        insertion = hasattr(env.task.scene, "pins")
        done = False
        while not done:
            action = expert.act(obs)
            phase = expert.phase
            forces.clear()
            obs, _, terminated, truncated, step_info = env.step(action)
            done = terminated or truncated
            rows["skin"].append(obs["skin"])
            rows["proprio"].append(obs["proprio"])
            rows["force"].append(np.mean(forces))
            rows["phase"].append(phase)
            m = env.task.scene.measure() if insertion else {"offset": np.full(2, np.nan), "depth": np.nan}
            rows["offset"].append(m["offset"])
            rows["depth"].append(m["depth"])
        ep = {k: np.array(v) for k, v in rows.items()}
        baseline = np.median(ep["skin"][1], axis=0)  # see BASELINE
        ep["change"] = np.linalg.norm(ep["skin"].mean(1) - baseline, axis=1)  # uT, for the printout
        ep["skin"] = skin_features(ep.pop("skin"), baseline)
        ep["success"] = bool(step_info["success"])
        out.append(ep)
        pressed, scored = labels(ep["force"])
        print(f"episode {i}: {len(ep['phase'])} steps, {pressed.mean():.0%} pressed, "
              f"{1 - scored.mean():.0%} light touch, {'ok' if ep['success'] else 'failed'}", flush=True)
    env.close()
    return out


def aimed_press(env, config: dict, aim: np.ndarray, seed: int):
    """Reset env to config; the no-touch expert with no perception error or noise, aimed `aim` (m, along the
    fixture's x and y) off the holes: it lowers the pins there and presses in place. Returns (obs, expert)."""
    obs, info = env.reset(config=config, seed=seed)
    expert = make_expert(env, seed=seed, touch=False, perception_mm=0.0, perception_yaw_deg=0.0, perturb_deg=0.0)
    expert.reset(obs, info)
    # Its guess is for the nominal grasp: take the grasp's offset along the pad (fixture x) out, then aim off.
    turn = rot(yaw_quat(np.radians(config["fixture"]["yaw_deg"])))[:2, :2]
    expert.goal[:2] += turn @ (np.asarray(aim) - [config["grasp"]["offset_x"], 0.0])
    return obs, expert


def held_press(task: str, trials: int, seed: int) -> dict:
    """Per trial: the last step's mean skin reading, proprio, and the pins' offset (m) and depth (m) then."""
    env = make_env(task, sensors=("skin",), camera_hz=0)
    rng = np.random.default_rng(seed)
    out = {"skin": [], "proprio": [], "offset": [], "depth": [], "axis": []}
    for i in range(trials):
        config = env.task.sample_config(rng)
        axis = i % 2
        aim = np.zeros(2)
        aim[axis] = rng.choice([-1.0, 1.0]) * rng.uniform(PRESS_MIN, env.task.lead_in)
        aim[1 - axis] = rng.uniform(-PRESS_ACROSS, PRESS_ACROSS)
        obs, expert = aimed_press(env, config, aim, seed + i)
        for _ in range(PRESS_STEPS):
            obs, _, terminated, _, _ = env.step(expert.act(obs))
            if terminated:
                break
        m = env.task.scene.measure()
        for key, value in (("skin", obs["skin"].mean(0)), ("proprio", obs["proprio"]), ("offset", m["offset"]),
                           ("depth", m["depth"]), ("axis", axis)):
            out[key].append(value)
    env.close()
    return {k: np.array(v) for k, v in out.items()}


def leave_one_out(x: np.ndarray, y: np.ndarray) -> float:
    """Balanced accuracy of the logistic probe, each sample predicted by a probe fit on all the others."""
    pred = np.array([fit_logistic(np.delete(x, i, 0), np.delete(y, i))(x[i:i + 1])[0] for i in range(len(y))])
    return balanced_accuracy(y, pred)


def fit_logistic(x: np.ndarray, y: np.ndarray, steps: int = 2000, lr: float = 0.5, l2: float = 1e-3):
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
    """Fit on train, balanced accuracy on test; label(ep) -> (y, scored) per step."""
    def stack(eps):
        parts = [(e[feature], *label(e)) for e in eps]
        return (np.concatenate([x[k] for x, _, k in parts]), np.concatenate([y[k] for _, y, k in parts]))
    (x_tr, y_tr), (x_te, y_te) = stack(train), stack(test)
    if y_tr.all() or not y_tr.any():
        return float("nan")
    return balanced_accuracy(y_te, fit_logistic(x_tr, y_tr)(x_te))


def held_press_report(task: str, trials: int, seed: int) -> int:
    if task not in LEAD_IN_TASKS:
        raise SystemExit(f"--held-press needs a task whose holes have lead-ins ({', '.join(LEAD_IN_TASKS)}), "
                         f"got {task!r}")
    if trials < 8:
        raise SystemExit(f"--held-press must be >= 8 (four or more trials per axis), got {trials}")
    r, band = held_press(task, trials, seed), dipped(task)
    went_in, on_face = r["depth"] > band[1], r["depth"] < band[0]
    print(f"{trials} held presses: {went_in.sum()} went in, {on_face.sum()} rest on the face, "
          f"{trials - went_in.sum() - on_face.sum()} between ({band[0] / MM:.2f}-{band[1] / MM:.0f} mm down)")
    for axis, name in enumerate("xy"):
        sel = (r["axis"] == axis) & ~went_in & ~on_face
        y = r["offset"][sel, axis] < 0
        if y.all() or not y.any():
            print(f"which way the hole is along the fixture's {name}: one side only in {sel.sum()} trials, not scored")
            continue
        print(f"which way the hole is along the fixture's {name} ({sel.sum()} trials, leave one out): skin "
              f"{leave_one_out(r['skin'][sel], y):5.1%}, proprio {leave_one_out(r['proprio'][sel], y):5.1%}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--task", required=True, choices=TASKS)
    ap.add_argument("--episodes", type=int, default=12)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--held-press", type=int, default=0, metavar="N", help="plug, usb: N held presses instead")
    args = ap.parse_args(argv)
    if args.held_press:
        return held_press_report(args.task, args.held_press, args.seed)
    if args.episodes < 2:
        raise SystemExit(f"--episodes must be >= 2 (some to fit, some held out), got {args.episodes}")
    eps = record(args.task, args.episodes, args.seed)
    n_test = max(1, int(round(len(eps) * HELD_OUT)))
    train, test = eps[:-n_test], eps[-n_test:]
    scored = np.concatenate([labels(e["force"])[1] for e in eps])
    print(f"fit on {len(train)} episodes, tested on {n_test} held-out episodes; "
          f"{(~scored).sum()} of {len(scored)} steps are light touches ({TOUCH_N}-{PRESSED_N} N), not scored")

    def fmt(v: float) -> str:
        return "  n/a" if np.isnan(v) else f"{v:5.1%}"

    def is_pressed(e):
        return labels(e["force"])

    print(f"free vs pressed: balanced accuracy skin {fmt(probe(train, test, 'skin', is_pressed))}, "
          f"proprio {fmt(probe(train, test, 'proprio', is_pressed))}")
    phases = list(dict.fromkeys(ph for e in eps for ph in e["phase"]))
    for phase in phases[1:]:  # the first phase (free approach) is what the later ones are told apart from
        def is_phase(e, ph=phase):
            return e["phase"] == ph, np.ones(len(e["phase"]), bool)
        print(f"phase {phase:9s} vs rest: skin {fmt(probe(train, test, 'skin', is_phase))}, "
              f"proprio {fmt(probe(train, test, 'proprio', is_phase))}")

    band = dipped(args.task) if args.task in LEAD_IN_TASKS else (np.inf, -np.inf)  # card, book: no slope

    def on_slope(e):
        return labels(e["force"])[0] & (e["depth"] > band[0]) & (e["depth"] < band[1])

    n_dipped = sum(int(on_slope(e).sum()) for e in test)
    for axis, name in enumerate("xy" if n_dipped else ""):
        def hole_ahead(e, a=axis):
            return e["offset"][:, a] < 0, on_slope(e)
        print(f"which way the hole is along the fixture's {name}, pins pressed {band[0] / MM:.2f}-"
              f"{band[1] / MM:.0f} mm below the face ({n_dipped} test steps): skin "
              f"{fmt(probe(train, test, 'skin', hole_ahead))}, "
              f"proprio {fmt(probe(train, test, 'proprio', hole_ahead))}")
    change = np.concatenate([e["change"] for e in eps])
    pressed = np.concatenate([labels(e["force"])[0] for e in eps])
    for name, sel in (("free", scored & ~pressed), ("pressed", pressed)):
        if sel.any():
            c = change[sel]
            print(f"skin change |reading - baseline| (uT), {name:7s}: median {np.median(c):6.1f}, "
                  f"95th pct {np.percentile(c, 95):6.1f}, max {c.max():6.1f}  ({sel.sum()} steps)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
