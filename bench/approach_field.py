"""Where does the demos' mean approach lead a policy that does not read where the fixture is?

    python -m bench.approach_field --data demos/book.zarr [--neighbours 20]

Before its first touch the expert heads for the fixture (book: the red book's spine in the shuffled row), so
its approach is a function of where the hand is relative to the fixture, which only the scene tells. An MSE
policy learns the mean of the demos' moves given what it reads. This measures that mean from the demos for
two readers, with nothing learned: one that knows only where the hand is (the hand in the cameras, or
proprioception: blind to the fixture) and one that knows where the hand is relative to the fixture (what a
policy gets when its encoder reads the scene). Per reader:

    R^2       of the expert's sideways move at every approach step, predicted by the mean move of the
              --neighbours nearest approach steps of the other demos in the reader's features; also over
              the steps before the hand has moved STILL_MM from its start, where only the scene says which way
    end       following that mean move from each demo's start down to the height that demo touched at (or
              for as many steps as the longest approach): how far (sideways) it ends from where that demo
              touched, its last step's speed, where the ends
              lie on average and their spread over the demos (a blind reader ends at one place whatever
              the scene)

The blind reader is what a policy falls back to while its encoder has not learned to read the fixture;
the two readers' R^2 bound what any policy can fit of the approach. Approach steps are those before the
store's skin first reads a touch (bench.replay.phases), so the store must hold AnySkin readings.
"""
import sys
from pathlib import Path

import numpy as np
import typer

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import schema  # noqa: E402
from bench.face_field import nearest, neighbour_means  # noqa: E402
from bench.probe_vision import fixture_places  # noqa: E402
from bench.replay import STILL_MM, open_skin_store, phases  # noqa: E402
from data.store import EpisodeStore  # noqa: E402

READERS = ("hand only", "hand from the fixture")


def approach_steps(store: EpisodeStore) -> dict:
    """Every approach step of every demo: the hand's position and the expert's commanded move (mm) and the
    episode; also each demo's start and its fixture's xy (mm)."""
    fixture = fixture_places(store)[:, :2] * 1000
    rows = {"hand": [], "move": [], "episode": [], "still": []}
    starts = []
    for i in range(len(store)):
        ep = store.episode(i, keys=["action", "proprio", schema.SKIN])
        hand = ep["proprio"][:, :3].astype(np.float64) * 1000
        label = phases(ep[schema.SKIN], ep["proprio"][:, 2])
        steps = np.flatnonzero(label == 0) if (label > 0).any() else np.arange(0)  # never touched: no approach
        rows["hand"].append(hand[steps])
        rows["move"].append(ep["action"][steps, :3].astype(np.float64) * 1000)
        rows["episode"].append(np.full(len(steps), i))
        rows["still"].append(np.linalg.norm(hand[steps] - hand[0], axis=1) < STILL_MM)
        starts.append(hand[0])
    return {**{k: np.concatenate(v) for k, v in rows.items()}, "start": np.array(starts),
            "fixture_xy": fixture}


def features(hand: np.ndarray, fixture_xy: np.ndarray, reader: str) -> np.ndarray:
    """The reader's features of hand positions (mm): as they are, or relative to the fixture (at zero height)."""
    return hand if reader == READERS[0] else hand - np.c_[fixture_xy, np.zeros(len(fixture_xy))]


def follow(start: np.ndarray, fixture: np.ndarray, touch_z: float, rows: dict, episode: int, reader: str, k: int,
           steps: int) -> tuple[np.ndarray, float]:
    """From `start` (mm), step by the mean move of the k nearest approach steps of the other demos in the
    reader's features until at `touch_z` (mm) or `steps` taken: the end position (mm) and the last step's
    sideways speed (mm/step)."""
    other = rows["episode"] != episode
    at = rows["fixture_xy"][rows["episode"][other]]
    table, moves = features(rows["hand"][other], at, reader), rows["move"][other]
    here = start.copy()
    step = np.zeros(3)
    for _ in range(steps):
        if here[2] <= touch_z:
            break
        d = np.linalg.norm(table - features(here[None], fixture[None], reader), axis=1)
        step = moves[nearest(d, k)].mean(0)
        here = here + step
    return here, float(np.linalg.norm(step[:2]))


def r2(predicted: np.ndarray, moves: np.ndarray) -> float:
    spread = ((moves - moves.mean(0)) ** 2).sum()
    return float(1 - ((predicted - moves) ** 2).sum() / spread) if spread > 0 else float("nan")


def main(data: Path = typer.Option(..., help="an AnySkin episode store recorded by record.py"),
         neighbours: int = typer.Option(20, help="approach steps of the other demos averaged per prediction")):
    if neighbours < 1:
        raise typer.BadParameter("must be at least 1", param_hint="--neighbours")
    store = open_skin_store(data, "--data")
    try:
        rows = approach_steps(store)
    except ValueError as e:
        raise typer.BadParameter(str(e), param_hint="--data") from None
    demos = np.unique(rows["episode"])
    if len(demos) < 2:
        raise typer.BadParameter(f"{data}: approach steps in {len(demos)} demo(s); the mean move of other "
                                 "demos needs at least 2", param_hint="--data")
    longest = int(np.bincount(rows["episode"]).max())
    touch = np.full((len(store), 3), np.nan)  # where each demo's approach ended: its first touch
    for i in demos:
        touch[i] = rows["hand"][rows["episode"] == i][-1]
    spread = rows["fixture_xy"][demos].std(0)
    print(f"{store.attrs['task']}: {len(rows['move'])} approach steps in {len(demos)} demos (the longest "
          f"{longest}); the fixture's spread over them {spread[0]:.1f} mm in x, {spread[1]:.1f} mm in y")
    print(f"| the policy reads | R^2 of the expert's sideways move | in the first {STILL_MM:g} mm "
          "| followed: end from the demo's touch, median mm | 90th pct mm | last step mm/step "
          "| the ends' mean x, y, z mm | their spread in x, y mm |\n|---|---|---|---|---|---|---|---|")
    for reader in READERS:
        at = rows["fixture_xy"][rows["episode"]]
        predicted = neighbour_means(features(rows["hand"], at, reader), rows["move"], rows["episode"], neighbours)
        ends, speeds = zip(*(follow(rows["start"][i], rows["fixture_xy"][i], touch[i, 2], rows, i, reader,
                                    neighbours, longest) for i in demos))
        ends = np.array(ends)
        miss = np.linalg.norm(ends[:, :2] - touch[demos, :2], axis=1)
        sx, sy = ends[:, :2].std(0)
        still = rows["still"]
        print(f"| {reader} | {r2(predicted[:, :2], rows['move'][:, :2]):.2f} "
              f"| {r2(predicted[still, :2], rows['move'][still, :2]):.2f} | {np.median(miss):.1f} "
              f"| {np.percentile(miss, 90):.1f} | {np.median(speeds):.2f} | "
              + ", ".join(f"{v:.0f}" for v in ends.mean(0)) + f" | {sx:.1f}, {sy:.1f} |")


if __name__ == "__main__":
    typer.run(main)
