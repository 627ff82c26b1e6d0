"""Fixed train, validation and test splits of the reach task family, and the protocol they serve.

A reach task is one reset of ``MyBotArmReach-v1`` (default keywords): ``env.reset(seed=s)``
draws its start pose, target pose and reference from the seed alone, so a split is a range of
reset seeds. (v0 draws the same way, but the posture its IK ends at
depends on the CPU's round-off on about a third of the reaches, which made a stored optimum
valid only on the machine kind that planned it.) The three ranges are disjoint and fixed;
results on the test split are comparable across versions only while the env's sampling stays
the same, which the stored optimum checks (:mod:`mybot.agents.optimum` keeps each task's poses).

| split          | seeds             | tasks   | used for                                      |
|----------------|-------------------|---------|-----------------------------------------------|
| ``train``      | 0 - 99,999        | 100,000 | demonstrations, DAgger, RL training           |
| ``validation`` | 100,000 - 100,199 | 200     | every choice (settings, checkpoints, stops)   |
| ``test``       | 200,000 - 200,999 | 1,000   | the reported benchmark, scored once at the end |
| ``fresh``      | 400,000 - 400,999 | 1,000   | a check that no recipe runs, outside the rest  |

The protocol: validation is the only split any choice sees (hyperparameters and other
settings, which checkpoint or ensemble member to keep, when to stop); the test split is scored
once, on the finished policy, and its score changes nothing. ``mybot learn`` scores it as its
recipe's last step, on the saved policy directory alone
(:func:`mybot.agents.learning.scores.score_test`). Training code never draws a test seed nor
reads the test split's stored optimum (``tests/agents/learning/test_learn.py`` runs the
learning pipeline and ``mybot train`` with both sealed, opened for that final step alone). The
test split's first 100 seeds were the whole split before it grew to 1,000. The ``fresh`` split,
chosen once after the test split had been scored by earlier policies, is reaches nobody trained,
tuned or tested on: ``mybot benchmark --split fresh`` checks that a policy's test row holds
there; no recipe and no training code reads it (sealed like test).
"""

from __future__ import annotations

from typing import Literal, get_args

TASK_FAMILY_ENV_ID = "MyBotArmReach-v1"
"""The task family the splits index (its default keywords)."""

SplitName = Literal["train", "validation", "test", "fresh"]
SPLIT_NAMES: tuple[str, ...] = get_args(SplitName)

SPLITS: dict[str, range] = {
    "train": range(0, 100_000),
    "validation": range(100_000, 100_200),
    "test": range(200_000, 201_000),
    "fresh": range(400_000, 401_000),
}
"""Reset seeds of each split."""


def split_seeds(split: str, count: int | None = None) -> list[int]:
    """The first ``count`` reset seeds of ``split`` (all of them by default).

    Raises
    ------
    ValueError
        For an unknown split, or a count that is not between 1 and the split's size.
    """
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLIT_NAMES}, got {split!r}")
    seeds = SPLITS[split]
    if count is None:
        return list(seeds)
    if not 1 <= count <= len(seeds):
        raise ValueError(
            f"count must be between 1 and {len(seeds)} (the {split} split's size), got {count}"
        )
    return list(seeds[:count])


def split_of(seed: int) -> str:
    """The split a reset seed belongs to.

    Raises
    ------
    ValueError
        For a seed outside every split.
    """
    for name, seeds in SPLITS.items():
        if seed in seeds:
            return name
    raise ValueError(f"seed {seed} lies in no split ({', '.join(map(str, SPLITS.items()))})")
