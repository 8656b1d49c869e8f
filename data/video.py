"""Episode videos: the four cameras tiled, the 15 skin channels plotted live beneath them.

Drawn with OpenCV alone (fast, no matplotlib in the loop); one frame per control step, 10 fps.
Beside each video a PNG still of its last frame, which carries the whole episode's skin trace.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

import schema

TILE = 2 * schema.IMAGE_SIZE  # the 2 x 2 camera mosaic is 256 x 256
PLOT_H = 120
CHIP_COLOURS = [(230, 230, 230), (80, 80, 255), (80, 200, 80), (255, 160, 60), (60, 200, 230)]  # BGR per chip
AXIS_STYLE = {0: 1, 1: 1, 2: 2}  # line thickness per axis: z drawn bolder


def mosaic(frames: dict) -> np.ndarray:
    """{camera: (128,128,3) RGB} -> (256, 256, 3) RGB in schema.CAMERAS order."""
    imgs = [frames[c] for c in schema.CAMERAS]
    return np.vstack([np.hstack(imgs[:2]), np.hstack(imgs[2:])])


def skin_panel(skin: np.ndarray, upto: int, width: int, extra_panels: list | None = None) -> np.ndarray:
    """Plot baselined skin (T*10, 15) up to sample `upto` over the whole episode's time axis."""
    panel = np.full((PLOT_H, width, 3), 20, np.uint8)
    base = np.median(skin[:5], axis=0)
    delta = skin - base
    scale = max(float(np.abs(delta).max()), 50.0)  # uT; never zoom into pure noise
    xs = np.linspace(0, width - 1, len(skin)).astype(int)
    ys = (PLOT_H / 2 - delta / scale * (PLOT_H / 2 - 4)).astype(int)
    for ch in range(schema.SKIN_DIM):
        chip, axis = divmod(ch, 3)
        pts = np.stack([xs[:upto], ys[:upto, ch]], 1).reshape(-1, 1, 2).astype(np.int32)
        if len(pts) > 1:
            cv2.polylines(panel, [pts], False, CHIP_COLOURS[chip], AXIS_STYLE[axis])
    cv2.putText(panel, f"skin - baseline, +-{scale:.0f} uT", (4, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (200, 200, 200), 1)
    return panel[..., ::-1]  # drawn in BGR, returned RGB


def write_episode_video(path, episode: dict, caption: str = "") -> Path:
    """episode: store-style arrays (cameras (T, W, 128,128,3), optional skin (T, 10, 15) and digit_*).

    Writes path (mp4) and path with .png (the last frame)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    steps = len(episode[schema.CAMERAS[0]])
    skin = episode.get(schema.SKIN)
    skin = skin.reshape(-1, schema.SKIN_DIM) if skin is not None else None
    digits = [d for d in schema.DIGITS if d in episode]
    width = TILE + (schema.IMAGE_SIZE if digits else 0)
    height = TILE + (PLOT_H if skin is not None else 0)
    tmp = path.with_suffix(".tmp.mp4")
    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), schema.CONTROL_HZ, (width, height))
    for t in range(steps):
        frame = np.zeros((height, width, 3), np.uint8)
        frame[:TILE, :TILE] = mosaic({c: episode[c][t, -1] for c in schema.CAMERAS})
        for k, d in enumerate(digits):  # two DIGIT frames stacked beside the mosaic
            frame[k * schema.IMAGE_SIZE:(k + 1) * schema.IMAGE_SIZE, TILE:] = episode[d][t, -1]
        if skin is not None:
            frame[TILE:] = skin_panel(skin, (t + 1) * schema.window(schema.SKIN_HZ), width)
        bgr = np.ascontiguousarray(frame[..., ::-1])
        cv2.putText(bgr, f"{caption} t={t / schema.CONTROL_HZ:.1f}s", (4, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                    (255, 255, 255), 1)
        writer.write(bgr)
    writer.release()
    cv2.imwrite(str(path.with_suffix(".png")), bgr)
    tmp.replace(path)
    return path
