"""What can a policy that regresses the mean move learn of the expert's search at the face?

    python -m bench.face_field --data demos/plug.zarr [--neighbours 20]

An MSE policy learns the mean of the demos' moves given what it reads. Where the expert searches around
a guess of the socket that the policy cannot see (a person's perception error, drawn once per episode),
that mean is not the search: it is a slow drift toward where the socket really is, which in closed loop
stops at the point where the policy's own estimate puts the socket. This measures that mean directly
from the demos, for a policy that would read exactly:

    offset     where the hand is, relative to where the demo ends (every kept demo ends pushed home,
               so that is lined up with the slots to within their clearance)
    last move  the hand's sideways move over the step before (what an observation history shows)
    both       the two together

For every face step (bench.replay.phases) the expert's sideways move is predicted by the mean move of
the `--neighbours` nearest face steps, in those features, of the other demos. Printed per feature:
the R^2 of the expert's move, the predicted (mean) move's median speed, how much of it points toward
lined up and how much goes around it (counter-clockwise positive: a spiral around lined up keeps this
part, one around an unseen guess loses it); for the offset, also by distance from lined up.
"""
import sys
from pathlib import Path

import numpy as np
import typer

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import schema  # noqa: E402
from bench.replay import open_skin_store, phases  # noqa: E402
from data.store import EpisodeStore  # noqa: E402

BANDS_MM = (0, 1, 2, 4, 8, np.inf)


def face_steps(store: EpisodeStore) -> dict:
    """Every face step of every demo: offset from the demo's end, last observed move and the expert's
    commanded move (all sideways, mm), and the episode it belongs to."""
    rows = {"offset": [], "last_move": [], "move": [], "episode": []}
    for i in range(len(store)):
        ep = store.episode(i, keys=["action", "proprio", schema.SKIN])
        xy = ep["proprio"][:, :2].astype(np.float64) * 1000
        face = np.flatnonzero(phases(ep[schema.SKIN], ep["proprio"][:, 2]) == 1)
        face = face[face > 0]  # a last move needs a step before
        rows["offset"].append(xy[face] - xy[-1])
        rows["last_move"].append(xy[face] - xy[face - 1])
        rows["move"].append(ep["action"][face, :2].astype(np.float64) * 1000)
        rows["episode"].append(np.full(len(face), i))
    return {k: np.concatenate(v) for k, v in rows.items()}


def nearest(distances: np.ndarray, k: int) -> np.ndarray:
    """Indices of the k smallest distances and of every one tied with the k-th: where many rows share one
    place (every demo's first step, from one start), which of them count must not depend on their order."""
    kth = np.partition(distances, min(k, len(distances)) - 1)[min(k, len(distances)) - 1]
    return np.flatnonzero(distances <= kth)


def neighbour_means(features: np.ndarray, moves: np.ndarray, episodes: np.ndarray, k: int) -> np.ndarray:
    """Per row, the mean move of its k nearest rows in feature space among the OTHER episodes."""
    out = np.zeros_like(moves)
    for j in range(len(features)):
        other = np.flatnonzero(episodes != episodes[j])
        d = np.linalg.norm(features[other] - features[j], axis=1)
        out[j] = moves[other[nearest(d, k)]].mean(0)
    return out


def agreement(predicted: np.ndarray, moves: np.ndarray, offset: np.ndarray) -> dict:
    """R^2 of the moves, the predicted moves' median speed (mm/step), their mean component toward lined
    up (mm/step), the share of them with a positive one, and their mean component around lined up
    (mm/step, counter-clockwise positive)."""
    radius = np.maximum(np.linalg.norm(offset, axis=1), 1e-9)
    inward = -(predicted * offset).sum(1) / radius
    around = (offset[:, 0] * predicted[:, 1] - offset[:, 1] * predicted[:, 0]) / radius
    spread = ((moves - moves.mean(0)) ** 2).sum()
    return {"steps": len(moves), "r2": float(1 - ((predicted - moves) ** 2).sum() / spread) if spread > 0 else np.nan,
            "speed": float(np.median(np.linalg.norm(predicted, axis=1))),
            "inward": float(inward.mean()), "inward_share": float((inward > 0).mean()),
            "around": float(around.mean())}


def main(data: Path = typer.Option(..., help="an AnySkin episode store of plug or usb demos"),
         neighbours: int = typer.Option(20, help="face steps of the other demos averaged per prediction")):
    if neighbours < 1:
        raise typer.BadParameter("must be at least 1", param_hint="--neighbours")
    steps = face_steps(open_skin_store(data, "--data"))
    move, offset, episode = steps["move"], steps["offset"], steps["episode"]
    if len(np.unique(episode)) < 2:
        raise typer.BadParameter(f"{data}: face steps in {len(np.unique(episode))} demo(s); "
                                 "the mean move of other demos needs at least 2", param_hint="--data")
    speed = np.linalg.norm(move, axis=1)
    print(f"{len(move)} face steps in {len(np.unique(episode))} demos; expert: median speed "
          f"{np.median(speed):.2f} mm/step, median offset from the end {np.median(np.linalg.norm(offset, axis=1)):.1f} mm")
    print("| the policy reads | steps | R^2 of the expert's move | mean move's median speed mm/step "
          "| toward lined up mm/step | share toward | around lined up mm/step |\n|---|---|---|---|---|---|---|")
    features = {"offset": offset, "last move": steps["last_move"],
                "offset and last move": np.c_[offset, steps["last_move"]]}
    rows = {name: (neighbour_means(f, move, episode, neighbours), np.ones(len(move), bool))
            for name, f in features.items()}
    radius = np.linalg.norm(offset, axis=1)
    for lo, hi in zip(BANDS_MM[:-1], BANDS_MM[1:]):
        label = f"offset, {lo:g}-{hi:g} mm from lined up" if np.isfinite(hi) else f"offset, over {lo:g} mm"
        rows[label] = rows["offset"][0], (radius >= lo) & (radius < hi)
    for name, (predicted, band) in rows.items():
        if band.any():
            a = agreement(predicted[band], move[band], offset[band])
            cells = [a["r2"], a["speed"], a["inward"], a["inward_share"], a["around"]]
            print(f"| {name} | {a['steps']} | " + " | ".join("-" if np.isnan(v) else f"{v:.2f}" for v in cells) + " |")


if __name__ == "__main__":
    typer.run(main)
