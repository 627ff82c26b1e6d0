"""The H.264 video writer: read back with imageio's ffmpeg reader, same frames and size."""

import imageio.v2 as imageio
import numpy as np
import pytest

from mybot.experiments.rendering import write_video


def moving_square(count: int, height: int, width: int) -> np.ndarray:
    frames = np.full((count, height, width, 3), 30, dtype=np.uint8)
    for i in range(count):
        left = 4 * i
        frames[i, 10:30, left : left + 20] = (250, 200, 40)
    return frames


def test_video_reads_back_with_its_frame_count_size_and_pictures(tmp_path):
    frames = moving_square(count=12, height=48, width=96)
    path = write_video(frames, tmp_path / "motion.mp4", fps=25)
    with imageio.get_reader(path, format="FFMPEG") as reader:
        meta = reader.get_meta_data()
        video = np.stack(list(reader.iter_data()))
    assert meta["codec"] == "h264" and meta["fps"] == pytest.approx(25)
    assert video.shape == frames.shape
    error = np.abs(video.astype(int) - frames.astype(int)).mean(axis=(1, 2, 3))
    assert error.max() < 5  # lossy, but the same pictures (the square moves 4 px a frame)
    shifted = np.abs(video[1:].astype(int) - frames[:-1].astype(int)).mean(axis=(1, 2, 3))
    assert np.all(shifted > 2 * error[1:])


def test_odd_frame_sizes_are_refused(tmp_path):
    with pytest.raises(ValueError, match="even frame size"):
        write_video(moving_square(3, 47, 96), tmp_path / "odd.mp4")
