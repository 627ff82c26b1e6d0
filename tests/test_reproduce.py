"""``mybot reproduce`` at a reduced setting: every file, real images, the documented metrics."""

import json

import imageio.v3 as iio
import numpy as np
import pytest

from mybot.experiments.cli import main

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
    expected = {"metrics.json", "metrics.md", "motion.gif", "paper", "default", *FIGURES}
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


def test_metrics_have_the_documented_fields_and_beat_the_reference(reproduced):
    metrics = json.loads((reproduced / "metrics.json").read_text())
    assert metrics["paper_reported"]["torque_change_reduction_pct"] == 20.0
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
