"""Training samples from episode stores, at the 10 Hz control rate, held in RAM.

A sample at step t of an episode is what the policy sees at t and the CHUNK actions it should
take from t on (the SAME step, not t + 1, which was an off-by-one of the originals):

    cameras   latest frame of the step's window, uint8 (128, 128, 3)
    skin      latest reading minus the episode's baseline (median of its first 5 native-rate
              readings), uT; the model divides by the scale computed here over all training data
    digits    latest frame, raw uint8 or int16 minus the episode's first frame
    proprio   as recorded
    action    actions t .. t + CHUNK - 1, and a mask that is False past the episode's end

With an observation history of H steps, every observation is taken at t - H + 1 .. t (a time axis
after the batch), the episode's first step standing in for steps before its start.

Only the latest frame of each window is loaded, so a 96-demo recording with four cameras fits
in a few GB; sampling is then an index gather, far cheaper than a training step.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import torch

import schema
import visk
from data.store import EpisodeStore

PROPRIO_STD_FLOOR = 1e-2  # m or quaternion units: a constant field must not blow up at deploy
ACTION_HALF_RANGE_FLOOR = 1e-6  # a constant action dimension maps to 0, the Tanh centre


def open_stores(paths, modalities) -> list[EpisodeStore]:
    """Open every store and check it holds what the modalities read; ValueError says what is missing."""
    keys = schema.modality_keys(modalities)
    stores = []
    for path in paths:
        store = EpisodeStore.open(path, mode="r")
        if len(store) == 0:
            raise ValueError(f"{path} holds no episodes; record some with record.py")
        missing = [k for k in keys if k not in store.keys]
        if missing:
            raise ValueError(f"{path} has no {', '.join(missing)} (needed by modalities "
                             f"{','.join(schema.parse_modalities(modalities))}); the store has {', '.join(store.keys)}")
        stores.append(store)
    return stores


@dataclasses.dataclass
class Demos:
    """Episodes flattened to control steps; every array has one row per step unless noted."""
    keys: tuple[str, ...]  # what the policy reads
    digit_mode: str
    frames: dict[str, np.ndarray]  # camera / DIGIT key -> (N, 128, 128, 3) uint8
    first_frames: dict[str, np.ndarray]  # DIGIT key -> (E, 128, 128, 3) first frame per episode
    skin: np.ndarray  # (N, 15) baselined latest reading
    skin_readings: np.ndarray  # (M, 15) every baselined native-rate reading, for the scale
    proprio: np.ndarray  # (N, 8)
    actions: np.ndarray  # (N, 7)
    episode: np.ndarray  # (N,) episode number within these demos
    start: np.ndarray  # (N,) the first step of the row's episode
    end: np.ndarray  # (N,) one past the last step of the row's episode

    def __len__(self):
        return len(self.actions)


def load(stores, episode_ids, modalities, digit_mode: str = "raw") -> Demos:
    """Load the given episodes of each store (episode_ids[i] belongs to stores[i]) into RAM."""
    if digit_mode not in visk.DIGIT_MODES:
        raise ValueError(f"unknown DIGIT mode {digit_mode!r}; allowed: {', '.join(visk.DIGIT_MODES)}")
    keys = schema.modality_keys(modalities)
    image_keys = [k for k in keys if k in schema.CAMERAS + schema.DIGITS]
    parts = {name: [] for name in ("skin", "skin_readings", "proprio", "actions", "episode", "start", "end", *image_keys)}
    first = {k: [] for k in keys if k in schema.DIGITS}
    offset = episode = 0
    for store, ids in zip(stores, episode_ids):
        for i in ids:
            ep = store.episode(int(i), keys=[k for k in ("action", "proprio", *keys) if k in store.keys])
            n = len(ep["action"])
            for k in image_keys:  # copies: a view would keep the whole window (3 frames a step) alive
                parts[k].append(ep[k][:, -1].copy())
            for k in first:
                first[k].append(ep[k][0, 0].copy())
            if schema.SKIN in keys:
                readings = ep[schema.SKIN] - visk.skin_baseline(ep[schema.SKIN].reshape(-1, schema.SKIN_DIM))
                parts["skin"].append(readings[:, -1])
                parts["skin_readings"].append(readings.reshape(-1, schema.SKIN_DIM))
            parts["proprio"].append(ep["proprio"])
            parts["actions"].append(ep["action"])
            parts["episode"].append(np.full(n, episode))
            parts["start"].append(np.full(n, offset))
            parts["end"].append(np.full(n, offset + n))
            offset, episode = offset + n, episode + 1
    if not episode:
        raise ValueError("no episodes to load")
    cat = lambda name, rows: np.concatenate(parts[name]) if parts[name] else np.zeros((rows, schema.SKIN_DIM))
    return Demos(keys=keys, digit_mode=digit_mode,
                 frames={k: np.concatenate(parts[k]) for k in image_keys},
                 first_frames={k: np.stack(v) for k, v in first.items()},
                 skin=cat("skin", offset).astype(np.float32),  # zeros when the policy reads no skin
                 skin_readings=cat("skin_readings", 0).astype(np.float32),
                 proprio=np.concatenate(parts["proprio"]).astype(np.float32),
                 actions=np.concatenate(parts["actions"]).astype(np.float32),
                 episode=np.concatenate(parts["episode"]), start=np.concatenate(parts["start"]),
                 end=np.concatenate(parts["end"]))


def frozen_skin(demos: Demos) -> Demos:
    """The same demos with every step's skin reading replaced by its episode's first: a skin token that never
    feels a contact (the training-side twin of `evaluate.py run --ablate-skin`). The scale still comes from
    the real readings, so the policy's normalisation is the one a skin policy gets."""
    return dataclasses.replace(demos, skin=demos.skin[demos.start])


def statistics(demos: Demos) -> dict:
    """Normalisation the Policy carries in its buffers, from the training demos only."""
    low, high = demos.actions.min(0), demos.actions.max(0)
    stats = {"action_centre": (high + low) / 2,
             "action_half_range": np.maximum((high - low) / 2, ACTION_HALF_RANGE_FLOOR),
             "proprio_mean": demos.proprio.mean(0),
             "proprio_std": np.maximum(demos.proprio.std(0), PROPRIO_STD_FLOOR)}
    if len(demos.skin_readings):
        stats["skin_scale"] = visk.skin_scale(demos.skin_readings)
    return stats


class Sampler:
    """Random batches of steps with their own numpy generator (its state is checkpointed)."""

    def __init__(self, demos: Demos, seed: int, history: int = 1):
        self.demos, self.history = demos, history
        self.rng = np.random.default_rng(seed)

    def sample(self, batch_size: int) -> dict:
        return self.batch(self.rng.integers(0, len(self.demos), batch_size))

    def sweep(self, batch_size: int, max_samples: int):
        """Evenly spaced steps in a fixed order (no randomness): a stable validation set."""
        n = len(self.demos)
        index = np.unique(np.linspace(0, n - 1, min(n, max_samples)).round().astype(np.int64))
        for i in range(0, len(index), batch_size):
            yield self.batch(index[i:i + batch_size])

    def batch(self, index: np.ndarray) -> dict:
        """Step indices -> tensors: images as stored (uint8 HWC, int16 for DIGIT differences)."""
        d = self.demos
        seen = index  # the steps whose observations the policy sees: (B,), or (B, H) with a history
        if self.history > 1:
            seen = np.maximum(index[:, None] + np.arange(1 - self.history, 1), d.start[index, None])
        out = {}
        for k, frames in d.frames.items():
            first = d.first_frames[k][d.episode[seen]] if k in d.first_frames and d.digit_mode == "first" else None
            out[k] = torch.from_numpy(visk.digit_input(frames[seen], first))
        if schema.SKIN in d.keys:
            out[schema.SKIN] = torch.from_numpy(d.skin[seen])
        if "proprio" in d.keys:
            out["proprio"] = torch.from_numpy(d.proprio[seen])
        steps = index[:, None] + np.arange(schema.CHUNK)
        mask = steps < d.end[index, None]
        out["action"] = torch.from_numpy(d.actions[np.where(mask, steps, index[:, None])])
        out["mask"] = torch.from_numpy(mask.astype(np.float32))
        return out

    def state_dict(self) -> dict:
        return self.rng.bit_generator.state

    def load_state_dict(self, state: dict) -> None:
        self.rng.bit_generator.state = state
