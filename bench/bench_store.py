"""Store throughput: write frames/s, random-read samples/s (4 cameras + skin) and bytes per episode.

    python bench/bench_store.py [--episodes 4] [--steps 200]

Images are synthetic but TinyRenderer-like (smooth shading, flat-coloured boxes, no noise): pure
noise would not compress and a constant image would compress absurdly well. Re-run on a real
recording with `python record.py --summary` for its true bytes per episode.
"""
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import typer
from zarr.codecs import BloscCodec

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import data.store as store_mod  # noqa: E402
import schema  # noqa: E402
from data.store import EpisodeStore  # noqa: E402


def scene_frames(rng, n):
    yy, xx = np.mgrid[0:128, 0:128]
    base = np.stack([xx, yy, (xx + yy) // 2], -1).astype(np.float32)
    frames = np.empty((n, 128, 128, 3), np.uint8)
    for i in range(n):
        img = base.copy()
        x0, y0 = 40 + i % 30, 50 + (i // 3) % 20
        img[y0:y0 + 25, x0:x0 + 30] = (200, 60, 40)
        frames[i] = img.astype(np.uint8)
    return frames


def episode(keys, steps, rng):
    out = {}
    for key, (shape, dtype) in keys.items():
        if dtype == "uint8":
            out[key] = scene_frames(rng, steps * shape[0]).reshape(steps, *shape)
        else:
            out[key] = rng.normal(size=(steps, *shape)).astype(dtype)
    return out


def main(episodes: int = 4, steps: int = 200, samples: int = 2000):
    rng = np.random.default_rng(0)
    keys = schema.data_keys(("skin",))
    eps = [episode(keys, steps, rng) for _ in range(episodes)]
    frames_per_step = 4 * keys["cam1"][0][0]
    real_time_steps_per_s = schema.CONTROL_HZ
    print(f"{episodes} episodes x {steps} steps, 4 cameras at 30 Hz + skin at 100 Hz")
    print(f"{'compressor':<28} {'write frames/s':>14} {'MB/episode':>10} {'read samples/s':>14} {'x real time':>11}")
    for name, codec in [("zstd-3 bitshuffle", BloscCodec(cname="zstd", clevel=3, shuffle="bitshuffle")),
                        ("zstd-3 shuffle", BloscCodec(cname="zstd", clevel=3, shuffle="shuffle")),
                        ("lz4-5 shuffle", BloscCodec(cname="lz4", clevel=5, shuffle="shuffle"))]:
        store_mod.COMPRESSOR = codec
        tmp = Path(tempfile.mkdtemp())
        try:
            s = EpisodeStore.create(tmp / "b.zarr", task="plug", sensors=("skin",))
            t0 = time.perf_counter()
            for i, ep in enumerate(eps):
                s.append_episode(ep, seed=i, success=True)
            write = episodes * steps * frames_per_step / (time.perf_counter() - t0)
            mb = s.summary()["bytes"] / episodes / 1e6
            s = EpisodeStore.open(tmp / "b.zarr")
            idx = np.random.default_rng(1).integers(0, s.num_steps, samples)
            t0 = time.perf_counter()
            for t in idx:  # one sample = the latest frame of each camera + the skin window
                for cam in schema.CAMERAS:
                    s.read(cam, t, t + 1)
                s.read("skin", t, t + 1)
            read = samples / (time.perf_counter() - t0)
            print(f"{name:<28} {write:>14.0f} {mb:>10.2f} {read:>14.0f} {read / real_time_steps_per_s:>11.0f}")
        finally:
            shutil.rmtree(tmp)


if __name__ == "__main__":
    typer.run(main)
