"""Can the policy's image encoder read where the fixture is, from these demos, at this budget?

    python -m bench.probe_vision --data outputs/reproduce/demos/plug.zarr [--preset quick] [--steps 2000]

The vision-side twin of `python -m sim.probe` (which asks whether the skin feels contact). One preset
ImageEncoder per camera (cam1-3 and wrist, as a `cam,wrist` policy sees them) and a small head learn to
regress, from one control step's frames, the fixture's xy on the table (book: the red book's spine in the
shuffled row; "on the table": every step of an episode shares one label, so the demos hold as many labels
as episodes) and its xy relative to the TCP ("from the hand": what a policy servoing to the fixture needs);
the error is also given on the steps before the hand has left its start, where only the scene tells. Plug, usb
and card also learn the fixture's yaw relative to the hand's heading, which a card must match to ~2 deg to
drop into its slot.
Training uses the preset's batch size and learning rate for --steps steps on all but the last --held-out
episodes; the error is then measured on those.
A policy arriving at the fixture cannot be more precise than its encoder can localise: this bounds it.
"""
import sys
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import typer
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import schema  # noqa: E402
import visk  # noqa: E402
from data import sampler as sampling  # noqa: E402
from data.store import EpisodeStore  # noqa: E402
from sim.experts.feel import wrap  # noqa: E402
from sim.tasks.book import target_spine_xy  # noqa: E402
from sim.world import quat_to_matrix, rotvec_to_matrix  # noqa: E402

MODALITIES = "cam,wrist"
CAMERAS = schema.modality_keys(MODALITIES)
STILL = 0.01  # m: the hand this near its start, in the plane


def heading(proprio: np.ndarray) -> np.ndarray:
    """Per step: the TCP x axis's heading in the world xy plane (rad), from the proprio rotation vector."""
    ref = quat_to_matrix(schema.PROPRIO_REFERENCE_QUAT)
    r = np.stack([ref @ rotvec_to_matrix(rv) for rv in proprio[:, 3:6]])
    return np.arctan2(r[:, 1, 0], r[:, 0, 0])


def fixture_places(store: EpisodeStore) -> np.ndarray:
    """Per episode: the fixture's x, y on the table (m) and yaw (rad); book: the red book's spine, yaw 0."""
    book = store.attrs["task"] == "book"

    def place(config):  # a book configuration holds the row's order, the others the fixture's pose
        if book:
            return (*target_spine_xy(config), 0.0)
        f = config["fixture"]
        return f["x"], f["y"], np.radians(f["yaw_deg"])

    try:
        return np.array([place(store.meta(i)["info"]["config"]) for i in range(len(store))])
    except KeyError:
        raise ValueError(f"{store.path}: its episodes carry no fixture position (info.config.fixture) or book "
                         "order (info.config.order): record them with record.py") from None


def labels(store: EpisodeStore, demos: sampling.Demos) -> dict[str, tuple[np.ndarray, str]]:
    """Per step: name -> (target, unit): the fixture's xy on the table (book: the red book's spine) and
    relative to the TCP (m); plug, usb and card also its yaw relative to the hand's heading (rad)."""
    on_table = fixture_places(store)[demos.episode]
    out = {"xy on the table": (on_table[:, :2], "m"), "xy from the hand": (on_table[:, :2] - demos.proprio[:, :2], "m")}
    if store.attrs["task"] != "book":
        out["yaw from the hand"] = (wrap(on_table[:, 2] - heading(demos.proprio))[:, None], "rad")
    return out


def fit(demos: sampling.Demos, target: np.ndarray, train: np.ndarray, test: np.ndarray, preset: visk.Preset,
        steps: int, seed: int, desc: str = "fit") -> np.ndarray:
    """Train encoders + head on rows `train` to regress target (N, D); return the error (its units) on rows `test`."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    y = torch.tensor(target, dtype=torch.float32)
    mean, std = y[train].mean(0), y[train].std(0) + 1e-6
    encoders = nn.ModuleList(visk.ImageEncoder(preset) for _ in CAMERAS)
    head = nn.Sequential(nn.Linear(len(CAMERAS) * preset.token, preset.head_hidden), nn.ReLU(),
                         nn.Linear(preset.head_hidden, target.shape[1]))
    params = [*encoders.parameters(), *head.parameters()]
    opt = torch.optim.AdamW(params, lr=preset.lr, weight_decay=preset.weight_decay)

    def predict(rows):
        return head(torch.cat([enc(visk.images_to_tensor(torch.from_numpy(demos.frames[cam][rows])))
                               for enc, cam in zip(encoders, CAMERAS)], dim=1))

    for _ in tqdm(range(steps), desc=desc, leave=False):
        rows = rng.choice(train, preset.batch_size)
        loss = ((predict(rows) - (y[rows] - mean) / std) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        pred = torch.cat([predict(test[i:i + 64]) for i in range(0, len(test), 64)]) * std + mean
    return (pred - y[test]).norm(dim=1).numpy()


def main(data: Path = typer.Option(..., help="an episode store recorded by record.py"),
         preset: str = typer.Option("quick", help=f"encoder size, batch and learning rate: {', '.join(visk.PRESETS)}"),
         steps: int = typer.Option(2000, help="training steps"),
         held_out: int = typer.Option(6, help="the last this many episodes are the test set"),
         seed: int = typer.Option(0)):
    if preset not in visk.PRESETS:
        raise typer.BadParameter(f"unknown preset {preset!r}; allowed: {', '.join(visk.PRESETS)}", param_hint="--preset")
    try:  # a missing or foreign store, one without cameras, or without fixture positions
        store = sampling.open_stores([data], MODALITIES)[0]
        demos = sampling.load([store], [np.arange(len(store))], MODALITIES)
        targets = labels(store, demos)
    except ValueError as e:
        raise typer.BadParameter(str(e), param_hint="--data") from None
    if not 1 <= held_out < len(store):
        raise typer.BadParameter(f"must be between 1 and {len(store) - 1} (the store has {len(store)} episodes), "
                                 f"got {held_out}", param_hint="--held-out")
    is_test = demos.episode >= len(store) - held_out
    train, test = np.flatnonzero(~is_test), np.flatnonzero(is_test)
    print(f"{data}: {len(store) - held_out} episodes to fit ({len(train)} steps), {held_out} held out; "
          f"preset {preset}, {steps} steps of {visk.PRESETS[preset].batch_size}")
    # Later in an episode the hand stands at the target, so the cameras show where it is by where the hand is;
    # only the steps before the hand has moved say whether the encoder reads the scene itself.
    first = np.unique(demos.episode, return_index=True)[1]
    moved = np.linalg.norm(demos.proprio[:, :2] - demos.proprio[first[demos.episode], :2], axis=1)
    still = moved[test] < STILL
    what = "red book" if store.attrs["task"] == "book" else "fixture"
    for name, (target, unit) in targets.items():
        scale, shown = (1000, "mm") if unit == "m" else (np.degrees(1), "deg")
        err = fit(demos, target, train, test, visk.PRESETS[preset], steps, seed, desc=name) * scale
        guess = np.linalg.norm(target[test] - target[train].mean(0), axis=1) * scale
        line = (f"{what} {name}: held-out error median {np.median(err):.1f} {shown}, 90th pct "
                f"{np.percentile(err, 90):.1f} {shown} (the training mean as the guess: median "
                f"{np.median(guess):.1f} {shown})")
        if still.any():
            line += (f"; before the hand has moved {STILL * 1000:.0f} mm ({still.sum()} steps): median "
                     f"{np.median(err[still]):.1f} {shown} (guess {np.median(guess[still]):.1f} {shown})")
        print(line, flush=True)


if __name__ == "__main__":
    typer.run(main)
