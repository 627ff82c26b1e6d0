"""Which reaches a learning run uses: train reaches in order, validation reaches, hard reaches.

The splits are those of :mod:`mybot.agents.task_splits`. A run takes its train reaches in
order: each stage the next unused ones (:class:`TrainReaches`), so no two stages share a reach
and the reaches a stage uses depend on the recipe alone. Hard reaches are those of a screening
where the policy met a joint range: its rollout's joint-range term of J (eq. 7's barrier on
the joint ranges) is above zero. Policies drift along the arm's self-motion, which eq. (7)'s
pose term does not weigh, into a range's barrier, and such reaches hold much of a policy's
excess over the optimum.

Nothing here hands out test reaches: the test split is the reported benchmark, never trained
or tuned on.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mybot.agents.task_splits import split_seeds


class TrainReaches:
    """The train split's seeds handed out in order, from train index ``first``."""

    def __init__(self, first: int = 0) -> None:
        self.used = first

    def take(self, count: int) -> list[int]:
        """The next ``count`` unused train seeds.

        Raises ``ValueError`` when the train split has fewer left."""
        seeds = split_seeds("train", self.used + count)[self.used :]
        self.used += count
        return seeds


def validation_reaches(count: int) -> list[int]:
    """The first ``count`` validation seeds (the only split a run chooses by)."""
    return split_seeds("validation", count)


def hard_reaches(seeds: Sequence[int], joint_range_costs: Sequence[float], limit: int) -> list[int]:
    """The screened ``seeds`` whose rollout met a joint range (``joint_range_costs`` > 0),
    largest cost first (ties in screening order), at most ``limit``.

    Raises ``ValueError`` when none met one."""
    costs = np.asarray(joint_range_costs, dtype=float)
    met = int(np.count_nonzero(costs > 0))
    if met == 0:
        raise ValueError(
            f"the policy met no joint range on the {len(seeds)} screened reaches; screen more "
            "(hard.screen) or leave the hard stage out"
        )
    order = np.argsort(-costs, kind="stable")
    return [int(seeds[k]) for k in order[: min(met, limit)]]


def anchor_reaches(
    seeds: Sequence[int], hard: Sequence[int], count: int, rng: np.random.Generator
) -> list[int]:
    """``count`` of the screened ``seeds`` outside the ``hard`` set, drawn without replacement,
    in screening order.

    Raises ``ValueError`` if fewer are left."""
    others = [seed for seed in seeds if seed not in set(hard)]
    if count > len(others):
        raise ValueError(
            f"{count} anchor reaches asked for, but only {len(others)} screened reaches are not "
            "hard: screen more (hard.screen) or take fewer anchors"
        )
    chosen = set(rng.choice(len(others), count, replace=False).tolist())
    return [seed for k, seed in enumerate(others) if k in chosen]
