"""The zarr episode store: round trips, atomic appends under SIGKILL, validation, splits."""
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import zarr

import schema
from data.store import EpisodeStore, StoreError

ROOT = Path(__file__).resolve().parents[1]


def fake_episode(keys: dict, length: int, seed: int) -> dict:
    """Deterministic content per (seed, key), so a reader can check every byte."""
    rng = np.random.default_rng(seed)
    out = {}
    for key, (shape, dtype) in keys.items():
        if dtype == "uint8":
            out[key] = rng.integers(0, 256, (length, *shape), dtype=np.uint8)
        else:
            out[key] = rng.normal(size=(length, *shape)).astype(dtype)
    return out


def make_store(path, n=3, sensors=("skin", "digit"), camera_hz=30, length=7):
    store = EpisodeStore.create(path, task="plug", sensors=sensors, camera_hz=camera_hz)
    episodes = [fake_episode(store.key_spec, length + i, seed=i) for i in range(n)]
    for i, ep in enumerate(episodes):
        store.append_episode(ep, seed=i, success=bool(i % 2 == 0), skin_instance=i, info={"config": {"x": 0.1 * i}})
    return store, episodes


def test_round_trip_every_key(tmp_path):
    store, episodes = make_store(tmp_path / "s.zarr")
    again = EpisodeStore.open(tmp_path / "s.zarr")
    assert len(again) == 3
    assert set(again.keys) == set(schema.data_keys(("skin", "digit")))
    assert again.key_spec["cam1"] == ((3, 128, 128, 3), "uint8")
    assert again.key_spec["skin"] == ((10, 15), "float32")
    for i, ep in enumerate(episodes):
        got = again.episode(i)
        for key, value in ep.items():
            assert got[key].dtype == value.dtype and got[key].shape == value.shape
            np.testing.assert_array_equal(got[key], value)
        meta = again.meta(i)
        assert meta == {"seed": i, "success": i % 2 == 0, "skin_instance": i, "info": {"config": {"x": 0.1 * i}}}
    assert again.episode_bounds(1) == (7, 15)
    assert again.summary()["episodes"] == 3 and again.summary()["length_max"] == 9


def test_digest_names_the_demos_to_the_last_bit(tmp_path):
    a, _ = make_store(tmp_path / "a.zarr", sensors=("skin",), camera_hz=10)
    b, _ = make_store(tmp_path / "b.zarr", sensors=("skin",), camera_hz=10, n=2)
    assert a.digest() != b.digest()  # a demo fewer
    episode = dict(fake_episode(b.key_spec, 9, seed=2))
    b.append_episode(episode, seed=2, success=True, skin_instance=2, info={"config": {"x": 0.2}})
    assert EpisodeStore.open(tmp_path / "b.zarr").digest() == a.digest()  # the same demos, written apart
    c, _ = make_store(tmp_path / "c.zarr", sensors=("skin",), camera_hz=10, n=2)
    episode["skin"] = episode["skin"].copy()
    episode["skin"][4, 3, 7] = np.nextafter(episode["skin"][4, 3, 7], np.float32(np.inf))  # one ulp of one reading
    c.append_episode(episode, seed=2, success=True, skin_instance=2, info={"config": {"x": 0.2}})
    assert c.digest() != a.digest()


def test_plain_zarr_sees_the_documented_layout(tmp_path):
    make_store(tmp_path / "s.zarr", sensors=("skin",), camera_hz=10)
    root = zarr.open_group(str(tmp_path / "s.zarr"), mode="r")
    assert root["data/wrist"].shape == (7 + 8 + 9, 1, 128, 128, 3)
    assert list(root["meta/episode_ends"][:]) == [7, 15, 24]
    assert root.attrs["rates"] == {"control": 10, "camera": 10, "skin": 100, "digit": 10}
    assert json.loads(str(root["meta/info"][2])) == {"config": {"x": 0.2}}


def test_bad_appends_are_refused(tmp_path):
    store, _ = make_store(tmp_path / "s.zarr", n=1, sensors=("skin",))
    ep = fake_episode(store.key_spec, 5, seed=9)
    with pytest.raises(StoreError, match="lacks keys"):
        store.append_episode({k: v for k, v in ep.items() if k != "skin"}, seed=0, success=True)
    with pytest.raises(StoreError, match="share one non-zero length"):
        store.append_episode({**ep, "skin": ep["skin"][:3]}, seed=0, success=True)
    with pytest.raises(StoreError, match="step shape"):
        store.append_episode({**ep, "skin": np.zeros((5, 10, 14), np.float32)}, seed=0, success=True)
    with pytest.raises(StoreError, match="read-only"):
        EpisodeStore.open(tmp_path / "s.zarr").append_episode(ep, seed=0, success=True)
    assert len(EpisodeStore.open(tmp_path / "s.zarr")) == 1


def test_create_refuses_existing_path_and_unknown_task(tmp_path):
    make_store(tmp_path / "s.zarr", n=1)
    with pytest.raises(StoreError, match="already exists"):
        EpisodeStore.create(tmp_path / "s.zarr", task="plug")
    with pytest.raises(StoreError, match="unknown task 'peg'; allowed: plug, usb, card, book"):
        EpisodeStore.create(tmp_path / "t.zarr", task="peg")


@pytest.mark.parametrize("damage, message", [
    ("not_zarr", "is not a zarr store"),
    ("foreign", "not a ViSk episode store"),
    ("newer", "newer than this code"),
    ("missing_key", r"lacks arrays \['data/skin'\]"),
    ("short", "data/action has 10 steps but the episodes need 24"),
    ("dtype", "data/proprio has dtype float64, expected float32"),
    ("shape", r"data/skin has step shape \(10, 14\), expected \(10, 15\)"),
])
def test_validation_errors(tmp_path, damage, message):
    path = tmp_path / "s.zarr"
    if damage == "not_zarr":
        path.mkdir()
    elif damage == "foreign":
        zarr.open_group(str(path), mode="w", zarr_format=3).attrs["hello"] = 1
    else:
        make_store(path, sensors=("skin",))
        root = zarr.open_group(str(path), mode="r+")
        if damage == "newer":
            root.attrs["schema_version"] = schema.SCHEMA_VERSION + 1
        elif damage == "missing_key":
            del root["data/skin"]
        elif damage == "short":
            root["data/action"].resize((10, 7))
        elif damage in ("dtype", "shape"):
            key, shape, dtype = ("proprio", (24, schema.PROPRIO_DIM), "float64") if damage == "dtype" else ("skin", (24, 10, 14), "float32")
            del root[f"data/{key}"]
            root["data"].create_array(name=key, shape=shape, dtype=dtype)
    with pytest.raises(StoreError, match=message):
        EpisodeStore.open(path)


def test_split_is_deterministic_and_disjoint(tmp_path):
    store, _ = make_store(tmp_path / "s.zarr", n=10, sensors=("skin",), camera_hz=10, length=2)
    train, val = store.split(0.2, seed=3)
    assert len(val) == 2 and len(train) == 8 and not set(train) & set(val)
    np.testing.assert_array_equal(store.split(0.2, seed=3)[1], val)
    assert any(not np.array_equal(store.split(0.2, seed=s)[1], val) for s in range(4, 10))
    with pytest.raises(ValueError, match="val_fraction"):
        store.split(1.5)


WRITER = textwrap.dedent("""
    import sys, numpy as np
    sys.path.insert(0, {root!r})
    from data.store import EpisodeStore
    from tests.test_store import fake_episode
    store = EpisodeStore.create({path!r}, task="card", sensors=("skin",), camera_hz=10)
    for i in range(10_000):
        store.append_episode(fake_episode(store.key_spec, 40, seed=i), seed=i, success=True)
        print(i, flush=True)
""")


def test_sigkill_mid_append_keeps_completed_episodes(tmp_path):
    """Kill a writer at several moments; each time every committed episode must read back exactly."""
    for trial, delay in enumerate((0.05, 0.3, 0.7)):
        path = tmp_path / f"k{trial}.zarr"
        proc = subprocess.Popen([sys.executable, "-c", WRITER.format(root=str(ROOT), path=str(path))],
                                stdout=subprocess.PIPE, text=True)
        proc.stdout.readline()  # the first episode is committed; the kill lands somewhere later
        time.sleep(delay)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        store = EpisodeStore.open(path)
        assert len(store) >= 1
        for i in range(len(store)):
            got = store.episode(i)
            for key, value in fake_episode(store.key_spec, 40, seed=i).items():
                np.testing.assert_array_equal(got[key], value)
        # A new writer cuts the torn tail and carries on.
        n = len(store)
        store = EpisodeStore.open(path, mode="a")
        store.append_episode(fake_episode(store.key_spec, 40, seed=n), seed=n, success=True)
        store = EpisodeStore.open(path)
        assert len(store) == n + 1 and store._data["skin"].shape[0] == 40 * (n + 1)
        np.testing.assert_array_equal(store.episode(n)["skin"], fake_episode(store.key_spec, 40, seed=n)["skin"])
