"""The zarr episode store: every demonstration of one recording, in one zarr v3 group.

Layout (replay-buffer convention: time on axis 0, all episodes concatenated)::

    plug.zarr/
      zarr.json                 attrs: schema_version, task, sensors, rates, cameras, keys, num_episodes, ...
      data/
        action    (T, 7)                float32   one row per 10 Hz control step
        proprio   (T, 7)                float32
        cam1..3   (T, Wc, 128, 128, 3)  uint8     Wc = camera_hz / 10 frames per control step
        wrist     (T, Wc, 128, 128, 3)  uint8
        skin      (T, 10, 15)           float32   100 Hz readings, 10 per control step (uT)
        digit_*   (T, Wc, 128, 128, 3)  uint8     only when DIGIT was recorded (rendered with the cameras)
      meta/
        episode_ends   (E,)  int64   cumulative end step of each episode
        seed           (E,)  int64
        success        (E,)  bool
        skin_instance  (E,)  int32
        info           (E,)  str     JSON per episode: task configuration, grasp offset, variation, ...

Every key is indexed by the control step, so one `episode_ends` serves them all and the native
rates live in the window axis. An append is atomic: all arrays are written first and the episode
becomes visible only when the group attribute `num_episodes` is rewritten (LocalStore writes
each key through a temporary file and a rename). A writer killed at any moment leaves the
previous episodes intact; the half-written tail is ignored by readers and cut off by the next
writer.
"""
from __future__ import annotations

import datetime
import hashlib
import json
from pathlib import Path

import numpy as np
import zarr
from zarr.codecs import BloscCodec

import schema

SOFTWARE_VERSION = "0.1.0"
COMPRESSOR = BloscCodec(cname="zstd", clevel=3, shuffle="bitshuffle")  # chosen by bench/bench_store.py
LOWDIM_CHUNK = 1024  # control steps per chunk for small arrays
META = {"seed": "int64", "success": "bool", "skin_instance": "int32"}


class StoreError(ValueError):
    """A store that is missing, not ours, or inconsistent. The message is one line for the user."""


class EpisodeStore:
    def __init__(self, root: zarr.Group, path: str, writable: bool):
        self.root, self.path, self.writable = root, path, writable
        self.attrs = dict(root.attrs)
        self.key_spec = {k: (tuple(s), d) for k, (s, d) in self.attrs["keys"].items()}
        self.keys = tuple(self.key_spec)
        self._data = {k: root["data"][k] for k in self.keys}
        self._meta = {k: root["meta"][k] for k in (*META, "info", "episode_ends")}
        self.num_episodes = int(self.attrs["num_episodes"])
        self.episode_ends = self._meta["episode_ends"][: self.num_episodes] if self.num_episodes else np.zeros(0, np.int64)

    # --- creating and opening -------------------------------------------------------
    @classmethod
    def create(cls, path, task: str, sensors=("skin",), camera_hz: int = schema.CAMERA_HZ,
               skin_hz: int = schema.SKIN_HZ, attrs: dict | None = None):
        if task not in schema.TASKS:
            raise StoreError(f"unknown task {task!r}; allowed: {', '.join(schema.TASKS)}")
        sensors = tuple(s for s in schema.SENSORS if s in sensors)
        if Path(path).exists():
            raise StoreError(f"{path} already exists; open it to append, or choose another path")
        keys = schema.data_keys(sensors, camera_hz, skin_hz)
        root = zarr.open_group(zarr.storage.LocalStore(str(path)), mode="w-", zarr_format=3)
        data, meta = root.create_group("data"), root.create_group("meta")
        for key, (shape, dtype) in keys.items():
            # Images: one control step per chunk, so a random sample decodes only what it needs.
            chunk = (1, *shape) if dtype == "uint8" else (LOWDIM_CHUNK, *shape)
            data.create_array(name=key, shape=(0, *shape), chunks=chunk, dtype=dtype, compressors=COMPRESSOR)
        for key, dtype in {**META, "episode_ends": "int64"}.items():
            meta.create_array(name=key, shape=(0,), chunks=(LOWDIM_CHUNK,), dtype=dtype)
        meta.create_array(name="info", shape=(0,), chunks=(LOWDIM_CHUNK,), dtype=str)
        root.attrs.update({
            **(attrs or {}),
            "format": "visk-episodes",
            "schema_version": schema.SCHEMA_VERSION,
            "software_version": SOFTWARE_VERSION,
            "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "task": task,
            "sensors": list(sensors),
            "rates": {"control": schema.CONTROL_HZ, "camera": camera_hz, "skin": skin_hz, "digit": camera_hz},
            "cameras": list(schema.CAMERAS),
            "keys": {k: [list(s), d] for k, (s, d) in keys.items()},
            "num_episodes": 0,
        })
        return cls(root, str(path), writable=True)

    @classmethod
    def open(cls, path, mode: str = "r"):
        """Open and validate; mode 'a' also cuts off the tail a killed writer may have left."""
        if mode not in ("r", "a"):
            raise StoreError(f"mode must be 'r' or 'a', not {mode!r}")
        if not (Path(path) / "zarr.json").exists():
            raise StoreError(f"{path} is not a zarr store (no zarr.json); record one with record.py")
        try:
            root = zarr.open_group(zarr.storage.LocalStore(str(path), read_only=mode == "r"), mode="r" if mode == "r" else "r+")
        except Exception as e:  # zarr raises several types for a foreign or broken tree
            raise StoreError(f"{path} is not a readable zarr v3 group: {e}") from None
        _validate_attrs(path, dict(root.attrs))
        for group, names in (("data", root.attrs["keys"]), ("meta", (*META, "info", "episode_ends"))):
            absent = [n for n in names if f"{group}/{n}" not in root]
            if absent:
                raise StoreError(f"{path} lacks arrays {[f'{group}/{n}' for n in absent]}")
        store = cls(root, str(path), writable=mode == "a")
        store._validate_arrays()
        if mode == "a":
            store._truncate_uncommitted()
        return store

    def _validate_arrays(self):
        n_steps = int(self.episode_ends[-1]) if self.num_episodes else 0
        if self.num_episodes and (np.any(np.diff(self.episode_ends) <= 0) or self.episode_ends[0] <= 0):
            raise StoreError(f"{self.path}: meta/episode_ends is not strictly increasing")
        for key, (shape, dtype) in self.key_spec.items():
            arr = self._data[key]
            if tuple(arr.shape[1:]) != shape:
                raise StoreError(f"{self.path}: data/{key} has step shape {tuple(arr.shape[1:])}, expected {shape}")
            if np.dtype(arr.dtype) != np.dtype(dtype):
                raise StoreError(f"{self.path}: data/{key} has dtype {arr.dtype}, expected {dtype}")
            if arr.shape[0] < n_steps:
                raise StoreError(f"{self.path}: data/{key} has {arr.shape[0]} steps but the episodes need {n_steps}")
        for key, arr in self._meta.items():
            if arr.shape[0] < self.num_episodes:
                raise StoreError(f"{self.path}: meta/{key} has {arr.shape[0]} entries, expected {self.num_episodes}")

    def _truncate_uncommitted(self):
        n_steps = int(self.episode_ends[-1]) if self.num_episodes else 0
        for arr in self._data.values():
            if arr.shape[0] != n_steps:
                arr.resize((n_steps, *arr.shape[1:]))
        for arr in self._meta.values():
            if arr.shape[0] != self.num_episodes:
                arr.resize((self.num_episodes,))

    # --- writing --------------------------------------------------------------------
    def append_episode(self, arrays: dict, seed: int, success: bool, skin_instance: int = 0, info: dict | None = None):
        if not self.writable:
            raise StoreError(f"{self.path} is open read-only; open it with mode='a' to append")
        missing = set(self.keys) - set(arrays)
        if missing:
            raise StoreError(f"episode lacks keys {sorted(missing)}; the store holds {list(self.keys)}")
        lengths = {len(arrays[k]) for k in self.keys}
        if len(lengths) != 1 or 0 in lengths:
            raise StoreError(f"episode arrays must share one non-zero length, got {sorted(lengths)}")
        (length,) = lengths
        start = int(self.episode_ends[-1]) if self.num_episodes else 0
        for key, (shape, dtype) in self.key_spec.items():
            value = np.asarray(arrays[key])
            if value.shape[1:] != shape:
                raise StoreError(f"episode key {key!r} has step shape {value.shape[1:]}, expected {shape}")
            arr = self._data[key]
            arr.resize((start + length, *shape))
            arr[start:] = value.astype(dtype, copy=False)
        e = self.num_episodes
        row = {"seed": seed, "success": success, "skin_instance": skin_instance,
               "info": json.dumps(info or {}, sort_keys=True), "episode_ends": start + length}
        for key, value in row.items():
            arr = self._meta[key]
            arr.resize((e + 1,))
            arr[e] = value
        self.root.attrs["num_episodes"] = e + 1  # the commit: one atomic key write
        self.num_episodes = e + 1
        self.attrs["num_episodes"] = e + 1
        self.episode_ends = np.append(self.episode_ends, start + length).astype(np.int64)

    # --- reading --------------------------------------------------------------------
    def __len__(self):
        return self.num_episodes

    @property
    def num_steps(self) -> int:
        return int(self.episode_ends[-1]) if self.num_episodes else 0

    def episode_bounds(self, i: int) -> tuple[int, int]:
        if not 0 <= i < self.num_episodes:
            raise IndexError(f"episode {i} out of range; the store has {self.num_episodes}")
        return (int(self.episode_ends[i - 1]) if i else 0), int(self.episode_ends[i])

    def read(self, key: str, start: int, end: int) -> np.ndarray:
        if key not in self._data:
            raise KeyError(f"no key {key!r}; the store holds {list(self.keys)}")
        return self._data[key][start:end]

    def episode(self, i: int, keys=None) -> dict:
        start, end = self.episode_bounds(i)
        return {k: self.read(k, start, end) for k in (keys or self.keys)}

    def meta(self, i: int) -> dict:
        self.episode_bounds(i)
        out = {k: self._meta[k][i].item() for k in META}
        out["info"] = json.loads(str(self._meta["info"][i]))
        return out

    def split(self, val_fraction: float = 0.1, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Episode-level split; at least one validation episode once there are two episodes."""
        if not 0 <= val_fraction < 1:
            raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
        order = np.random.default_rng(seed).permutation(self.num_episodes)
        n_val = min(max(int(round(val_fraction * self.num_episodes)), 1 if val_fraction > 0 else 0),
                    max(self.num_episodes - 1, 0))
        return np.sort(order[n_val:]), np.sort(order[:n_val])

    def digest(self) -> str:
        """A fingerprint of every demo (all arrays, episode ends, seeds, outcomes): stores recorded on two
        machines hold the same demos exactly when their digests agree, images and skin to the last bit."""
        h = hashlib.sha256(self.episode_ends.tobytes())
        for i in range(self.num_episodes):
            h.update(json.dumps(self.meta(i), sort_keys=True).encode())
            for k, v in sorted(self.episode(i).items()):
                h.update(np.ascontiguousarray(v).tobytes())
        return h.hexdigest()[:16]

    def summary(self) -> dict:
        """What a person wants to know about a store, without reading its images."""
        lengths = np.diff(np.concatenate([[0], self.episode_ends]))
        success = self._meta["success"][: self.num_episodes]
        nbytes = sum(f.stat().st_size for f in Path(self.path).rglob("*") if f.is_file())
        return {
            "path": self.path, "task": self.attrs["task"], "sensors": self.attrs["sensors"],
            "rates": self.attrs["rates"], "episodes": self.num_episodes, "steps": self.num_steps,
            "length_min": int(lengths.min()) if len(lengths) else 0,
            "length_mean": float(lengths.mean()) if len(lengths) else 0.0,
            "length_max": int(lengths.max()) if len(lengths) else 0,
            "success_rate": float(success.mean()) if len(success) else 0.0,
            "bytes": nbytes, "keys": list(self.keys),
        }


def _validate_attrs(path, attrs: dict):
    if attrs.get("format") != "visk-episodes":
        raise StoreError(f"{path} is a zarr group but not a ViSk episode store (no format='visk-episodes')")
    version = attrs.get("schema_version")
    if not isinstance(version, int) or version > schema.SCHEMA_VERSION:
        raise StoreError(f"{path} has schema version {version}, newer than this code's {schema.SCHEMA_VERSION}; update the toolkit")
    missing = [k for k in ("task", "sensors", "rates", "keys", "num_episodes") if k not in attrs]
    if missing:
        raise StoreError(f"{path} lacks store attributes {missing}")
