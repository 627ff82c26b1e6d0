"""The learning curve of a run scored as it learns: validation ratio against env steps."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

CURVE_FILE = "finetune_curve.png"


def plot_fine_tuning_curve(history: list[dict[str, Any]], path: Path) -> Path:
    """Mean, median and max validation ratio J / J_DDP of each scored iteration against the
    training env steps, with the DDP optimum's line at 1 (``history`` of the run's checkpoint)."""
    if not history:
        raise ValueError("the run has no scored iteration yet: nothing to plot")
    steps = [entry["env_steps"] for entry in history]
    figure, axes = plt.subplots(figsize=(6.5, 4))
    for key, style in (("mean_ratio", "o-"), ("median_ratio", "s--"), ("max_ratio", "^:")):
        axes.plot(steps, [entry[key] for entry in history], style, ms=3, label=key.split("_")[0])
    axes.axhline(1.0, color="k", lw=1, label="DDP optimum")
    axes.set(yscale="log", xlabel="training env steps", ylabel="J_policy / J_DDP (validation)")
    axes.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path
