"""The ONE camera layout: three static third-person views and the wrist view, 128x128 RGB.

All four are rendered with PyBullet's TinyRenderer (CPU, no shadows, no segmentation mask),
the fastest renderer on a machine without a GPU. Static cameras look at the task area
(x 0.30..0.60, y -0.25..0.25 on the table) from the front, the left and over the robot's right
shoulder; the wrist camera sits on the gripper body and looks along the fingers.

    python -m sim.cameras --out docs/views.png    # the README picture: four views of each task
"""
from __future__ import annotations

import argparse
import os

import numpy as np
import pybullet as p

from schema import CAMERAS, IMAGE_SIZE, STATIC_CAMERAS, WRIST_CAMERA

FOV_DEG = 50.0  # vertical field of view of every camera
NEAR, FAR = 0.01, 3.0  # m, clip planes
LIGHT_DIRECTION = (0.4, -0.5, 1.0)  # world frame, towards the light

# Static cameras in the world frame: eye, look-at point, up (m).
STATIC_LAYOUT = {
    "cam1": ((1.05, 0.00, 0.42), (0.45, 0.0, 0.05), (0, 0, 1)),  # front, facing the robot
    "cam2": ((0.50, 0.62, 0.32), (0.45, 0.0, 0.05), (0, 0, 1)),  # the robot's left side
    "cam3": ((0.05, -0.55, 0.50), (0.45, 0.0, 0.05), (0, 0, 1)),  # over the right shoulder
}
# The wrist camera in the TCP frame (z along the fingers): behind and above the fingertips,
# looking down along the fingers so that both tips and what they hold stay in view.
WRIST_LAYOUT = ((0.075, 0.0, -0.105), (0.0, 0.0, 0.03), (1.0, 0.0, 0.0))
assert tuple(STATIC_LAYOUT) == STATIC_CAMERAS

PROJECTION = p.computeProjectionMatrixFOV(FOV_DEG, 1.0, NEAR, FAR)


def _in_world(tcp_pos, tcp_rot: np.ndarray, point) -> np.ndarray:
    return np.asarray(tcp_pos) + tcp_rot @ np.asarray(point, float)


def view_matrix(name: str, tcp_pos=None, tcp_rot: np.ndarray | None = None) -> tuple[float, ...]:
    """PyBullet view matrix of one camera; the wrist camera needs the TCP pose (pos, 3x3 rotation)."""
    if name in STATIC_LAYOUT:
        eye, target, up = STATIC_LAYOUT[name]
    elif name == WRIST_CAMERA:
        if tcp_pos is None or tcp_rot is None:
            raise ValueError("the wrist camera needs the TCP pose (tcp_pos, tcp_rot)")
        eye_t, target_t, up_t = WRIST_LAYOUT
        eye, target = _in_world(tcp_pos, tcp_rot, eye_t), _in_world(tcp_pos, tcp_rot, target_t)
        up = tcp_rot @ np.asarray(up_t)
    else:
        raise ValueError(f"unknown camera {name!r}; allowed: {', '.join(CAMERAS)}")
    return p.computeViewMatrix(list(eye), list(target), list(up))


def render(client: int, name: str, tcp_pos=None, tcp_rot: np.ndarray | None = None) -> np.ndarray:
    """One (128, 128, 3) uint8 RGB frame."""
    _, _, rgba, _, _ = p.getCameraImage(IMAGE_SIZE, IMAGE_SIZE, view_matrix(name, tcp_pos, tcp_rot), PROJECTION,
                                        lightDirection=LIGHT_DIRECTION, shadow=0, renderer=p.ER_TINY_RENDERER,
                                        flags=p.ER_NO_SEGMENTATION_MASK, physicsClientId=client)
    return np.asarray(rgba, dtype=np.uint8).reshape(IMAGE_SIZE, IMAGE_SIZE, 4)[:, :, :3].copy()


def views_picture(images: dict[str, np.ndarray], scale: int = 2) -> np.ndarray:
    """The four views side by side, labelled, as one RGB image."""
    import cv2

    tiles = []
    for name in CAMERAS:
        tile = cv2.resize(images[name], None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
        cv2.putText(tile, name, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 0), 1, cv2.LINE_AA)
        tiles.append(tile)
    return np.concatenate(tiles, axis=1)


def main() -> None:
    import cv2

    from schema import TASKS, parse_tasks
    from sim import make_env
    from sim.tasks import TASKS as TASK_CLASSES

    ap = argparse.ArgumentParser(description="Save a picture of the four camera views, one row per task.")
    ap.add_argument("--out", default="docs/views.png")
    ap.add_argument("--tasks", default=",".join(TASKS))
    ap.add_argument("--variations", action="store_true", help="also a row for each of a task's Table II variations")
    args = ap.parse_args()
    try:
        tasks = parse_tasks(args.tasks)
    except ValueError as e:
        ap.error(str(e))
    rows = []
    for task in tasks:
        for variation in (None, *TASK_CLASSES[task].variations) if args.variations else (None,):
            env = make_env(task, sensors=("skin",), variation=variation, camera_hz=10)
            obs, _ = env.reset(config=env.task.held_out_configs()[0], seed=0)  # start pose, first held-out config
            rows.append(views_picture({name: obs[name][-1] for name in CAMERAS}))
            label = f"{task} {variation}" if variation else task
            cv2.putText(rows[-1], label, (8, rows[-1].shape[0] - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 0), 2)
            env.close()
    picture = np.vstack(rows)
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    cv2.imwrite(args.out, cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
    print(f"wrote {args.out} {picture.shape}")


if __name__ == "__main__":
    main()
