"""Episode videos: mp4 encoding (imageio + its bundled ffmpeg) and the tiling of camera views into one frame.

Below both generators/ (`farm replay`) and evaluation/ (episode videos), so both show episodes alike.
"""
from __future__ import annotations

import os
import tempfile

import numpy as np


def encode_mp4(frames: list[np.ndarray], fps: float) -> bytes:
    """H.264 mp4 bytes of uint8 (H, W, 3) frames; sides are padded to even sizes as yuv420p needs."""
    import imageio.v2 as imageio

    if not frames:
        raise ValueError("encode_mp4 needs at least one frame")
    h, w = frames[0].shape[:2]
    pad = ((0, h % 2), (0, w % 2), (0, 0))
    fd, path = tempfile.mkstemp(suffix=".mp4")
    os.close(fd)
    try:
        # macro_block_size=1: keep the env's own image size instead of rescaling to multiples of 16.
        with imageio.get_writer(path, fps=max(1.0, float(fps)), codec="libx264", quality=7,
                                macro_block_size=1, ffmpeg_log_level="error") as writer:
            for frame in frames:
                writer.append_data(np.pad(frame, pad, mode="edge"))
        with open(path, "rb") as f:
            return f.read()
    finally:
        os.unlink(path)


def tile_cameras(images: dict[str, np.ndarray]) -> np.ndarray:
    """All camera frames of one step side by side, in camera order."""
    return np.concatenate([images[c] for c in images], axis=1)
