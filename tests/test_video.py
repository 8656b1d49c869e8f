"""Episode videos: one frame per control step, the skin plot beneath the cameras, a still of the last frame."""
import cv2
import numpy as np

import schema
from data.video import PLOT_H, TILE, write_episode_video


def test_video_has_a_frame_per_step_and_a_still_with_the_skin_trace(tmp_path):
    steps, rng = 6, np.random.default_rng(0)
    episode = {c: rng.integers(0, 255, (steps, 1, *schema.IMAGE_SHAPE), dtype=np.uint8) for c in schema.CAMERAS}
    skin = np.zeros((steps, schema.window(schema.SKIN_HZ), schema.SKIN_DIM), np.float32)
    skin[3:] += 200.0  # a press half-way through
    episode[schema.SKIN] = skin
    path = write_episode_video(tmp_path / "ep.mp4", episode, caption="test")
    video = cv2.VideoCapture(str(path))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == steps
    still = cv2.imread(str(tmp_path / "ep.png"))
    assert still.shape == (TILE + PLOT_H, TILE, 3)
    panel = still[TILE:].astype(int)
    # the trace is drawn across the whole width by the last frame, and the press moved it off the centre line
    assert panel[:, -10:].max() > 100 and (np.abs(panel[:PLOT_H // 2 - 8] - 20) > 40).any()
    assert not list(tmp_path.glob("*.tmp.mp4"))
