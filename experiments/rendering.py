"""Offscreen renders of the arm: Fig. 6 snapshots and a side-by-side animation (GIF and MP4).

The MP4 is H.264 (yuv420p, playable in browsers) written by the ffmpeg binary that the
``imageio-ffmpeg`` wheel ships, so no system ffmpeg is needed.

Headless machines need an offscreen OpenGL backend chosen *before* mujoco is first imported:
``MUJOCO_GL=egl`` (Mesa, no extra package) or ``MUJOCO_GL=osmesa`` (Debian's libosmesa6). The
``mybot`` command sets ``egl`` unless MUJOCO_GL is already set.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import imageio.v3 as iio
import mujoco
import numpy as np

from mybot.experiments.figures import LabelledTrajectory


class ArmRenderer:
    """Renders joint configurations of the arm model offscreen from a named camera."""

    def __init__(
        self, model: mujoco.MjModel, width: int = 320, height: int = 240, camera: str = "side"
    ):
        self.model = model
        self.data = mujoco.MjData(model)
        self.camera = camera
        try:
            self.renderer = mujoco.Renderer(model, height=height, width=width)
        except mujoco.FatalError as error:
            raise RuntimeError(
                f"cannot create an offscreen OpenGL context (MUJOCO_GL="
                f"{os.environ.get('MUJOCO_GL', 'unset')}): set MUJOCO_GL=egl or osmesa before "
                "mujoco is first imported, or pass --no-render"
            ) from error

    def render(self, q: np.ndarray) -> np.ndarray:
        """An (height, width, 3) uint8 image of the arm at joint positions q."""
        self.data.qpos[:] = q
        mujoco.mj_forward(self.model, self.data)
        self.renderer.update_scene(self.data, camera=self.camera)
        return self.renderer.render().copy()

    def close(self) -> None:
        self.renderer.close()


def snapshot_indices(times: np.ndarray, every: float) -> np.ndarray:
    """Indices of the samples nearest to t = 0, every, 2 every, ... up to the end."""
    marks = np.arange(0.0, times[-1] + 1e-9, every)
    return np.array([int(np.argmin(np.abs(times - t))) for t in marks])


def plot_snapshots(
    renderer: ArmRenderer,
    trajectories: Sequence[LabelledTrajectory],
    times: np.ndarray,
    path: Path,
    every: float = 0.5,
) -> Path:
    """Fig. 6: one row per trajectory, a render every ``every`` seconds."""
    import matplotlib.pyplot as plt

    indices = snapshot_indices(times, every)
    figure, grid = plt.subplots(
        len(trajectories),
        len(indices),
        figsize=(2.4 * len(indices), 2.3 * len(trajectories)),
        squeeze=False,
    )
    for row, trajectory in zip(grid, trajectories, strict=True):
        for axes, index in zip(row, indices, strict=True):
            axes.imshow(renderer.render(trajectory.states[index, :7]))
            axes.set_xticks([])
            axes.set_yticks([])
            axes.set_title(f"t = {times[index]:.1f} s", fontsize=9)
        row[0].set_ylabel(trajectory.label)
    figure.suptitle(f"Fig. 6: snapshots every {every:.1f} s")
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)
    return path


def animation_frames(
    renderer: ArmRenderer,
    trajectories: Sequence[LabelledTrajectory],
    timestep: float,
    fps: int = 25,
) -> np.ndarray:
    """Frames (count, height, k width, 3) of the k trajectories side by side, in real time.

    One frame every ``1 / fps`` seconds of the trajectories (sampled every ``timestep``
    seconds), plus the last sample, so the animation ends where the motion ends.
    """
    if fps < 1:
        raise ValueError(f"fps must be a positive integer, got {fps!r}")
    stride = max(1, round(1 / (fps * timestep)))
    count = len(trajectories[0].states)
    indices = [*range(0, count, stride)]
    if indices[-1] != count - 1:
        indices.append(count - 1)
    return np.stack(
        [np.hstack([renderer.render(t.states[i, :7]) for t in trajectories]) for i in indices]
    )


def write_animation(frames: np.ndarray, path: Path, fps: int = 25) -> Path:
    """A looping GIF of ``frames`` (from :func:`animation_frames`) at ``fps`` frames per second."""
    iio.imwrite(path, frames, duration=1000 / fps, loop=0)
    return path


def write_video(frames: np.ndarray, path: Path, fps: int = 25) -> Path:
    """An H.264 MP4 of ``frames`` (count, height, width, 3) at ``fps`` frames per second.

    H.264 in yuv420p needs even frame sizes; odd ones are refused rather than rescaled.
    """
    height, width = frames.shape[1:3]
    if height % 2 or width % 2:
        raise ValueError(f"H.264 needs an even frame size, got {width} x {height} pixels")
    import imageio.v2 as imageio  # the ffmpeg plugin (imageio-ffmpeg) speaks the v2 API

    with imageio.get_writer(
        path, format="FFMPEG", fps=fps, codec="libx264", pixelformat="yuv420p", macro_block_size=2
    ) as writer:
        for frame in frames:
            writer.append_data(frame)
    return path
