"""``mybot reproduce`` at a reduced setting: every file, real images, metrics that a rollout
of the saved controls reproduces independently."""

import json

import gymnasium as gym
import imageio.v2 as imageio
import imageio.v3 as iio
import numpy as np
import pytest

import mybot_env  # noqa: F401  (registers the env ids)
from mybot.experiments.cli import main
from mybot.experiments.paper_experiment import PAPER_REPORTED

FIGURES = {
    "fig3_paths.png": (825, 1430),
    "fig4_position_error.png": (462, 770),
    "fig5_torques.png": (660, 1100),
    "fig6_snapshots.png": (460, 1200),
}


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    assert main(["reproduce", "--out", str(out), "--max-iterations", "2"]) == 0
    return out


def test_every_output_file_is_written(reproduced):
    expected = {"metrics.json", "metrics.md", "motion.gif", "motion.mp4", "paper", "default"}
    expected |= set(FIGURES)
    assert expected <= {path.name for path in reproduced.iterdir()}
    for preset in ("paper", "default"):
        assert {p.name for p in (reproduced / preset).iterdir()} == {
            "metrics.json",
            "trajectories.npz",
        }


@pytest.mark.parametrize("name", sorted(FIGURES))
def test_figures_are_real_images_of_the_expected_size(reproduced, name):
    image = iio.imread(reproduced / name)
    assert image.shape[:2] == FIGURES[name]
    pixels = image[..., :3].reshape(-1, 3)
    assert pixels.std(axis=0).max() > 10  # not blank
    assert len(np.unique(pixels[:: max(1, len(pixels) // 20000)], axis=0)) > 50


def test_animation_has_both_motions_over_time(reproduced):
    frames = iio.imread(reproduced / "motion.gif", index=None)
    assert frames.shape[0] > 40 and frames.shape[2] == 2 * 320
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 1  # the arm moved


def test_video_has_the_frames_of_the_animation(reproduced):
    gif = iio.imread(reproduced / "motion.gif", index=None)
    with imageio.get_reader(reproduced / "motion.mp4", format="FFMPEG") as reader:
        assert reader.get_meta_data()["codec"] == "h264"
        video = np.stack(list(reader.iter_data()))
    assert video.shape == (*gif.shape[:3], 3)
    # lossy, but the same pictures: far closer to its own GIF frame than to another one
    same = np.abs(video[-1].astype(int) - gif[-1, ..., :3]).mean()
    assert same < 0.5 * np.abs(video[0].astype(int) - gif[-1, ..., :3]).mean()


def test_metrics_have_the_documented_fields_and_beat_the_reference(reproduced):
    metrics = json.loads((reproduced / "metrics.json").read_text())
    assert metrics["paper_reported"] == PAPER_REPORTED
    assert metrics["warm_up_s"] > 0
    fields = {
        "cost",
        "torque_change_total",
        "torque_rate_cost",
        "final_position_error",
        "path_length",
    }
    for preset in ("paper", "default"):
        run = metrics[preset]
        assert fields <= run["reference"].keys() and fields <= run["optimized"].keys()
        assert run["optimized"]["cost"] < run["reference"]["cost"]
        assert run["preset"] == preset and run["iterations"] == 2
        assert run["torque_change_reduction_pct"] > 0
    table = (reproduced / "metrics.md").read_text()
    assert "| total torque change [N m] |" in table and "| paper |" in table
    reported = (
        f"| torque change reduction [%] | 0 | {metrics['paper']['torque_change_reduction_pct']:.1f}"
    )
    assert reported in table
    assert "wall time" not in table.split("\n\n")[0]  # machine-dependent: on its own line


@pytest.mark.parametrize("preset", ["paper", "default"])
def test_metrics_equal_an_independent_replay_of_the_saved_controls(reproduced, preset):
    """Cost: the saved controls replayed through ``env.step`` (minus the return, eq. 7).
    Torque change: sum of |tau_{i+1} - tau_i| over steps and joints, from the saved states."""
    metrics = json.loads((reproduced / preset / "metrics.json").read_text())
    with np.load(reproduced / preset / "trajectories.npz") as saved:
        states, actions = saved["optimized_states"], saved["optimized_actions"]
        reference_states = saved["reference_states"]
    env = gym.make("mybot_env:MyBotArm-v0")
    env.reset(seed=0)
    rewards, replayed = [], []
    for u in actions:
        observation, reward, *_ = env.step(env.unwrapped.action_from_torque_rate(u))
        rewards.append(reward)
        replayed.append(env.unwrapped.state.copy())
    env.close()
    np.testing.assert_allclose(np.array(replayed), states[1:], rtol=0, atol=1e-10)
    assert -sum(rewards) == pytest.approx(metrics["optimized"]["cost"], rel=1e-9)

    def torque_change(x: np.ndarray) -> float:
        return float(np.abs(np.diff(x[:, 14:], axis=0)).sum())

    before, after = torque_change(reference_states), torque_change(states)
    assert after == pytest.approx(metrics["optimized"]["torque_change_total"], rel=1e-9)
    assert metrics["torque_change_reduction_pct"] == pytest.approx(
        100 * (before - after) / before, rel=1e-9
    )
