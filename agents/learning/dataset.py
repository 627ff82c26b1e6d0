"""Labelled states aggregated across DAgger rounds, each round's kept on disk as it finishes.

A :class:`Samples` is what one round collected: the observations a rollout visited and the
expert's labels there (residual torque rates in Nm/s). The fit of round k sees the samples of
its rounds so far (DAgger's aggregation, :func:`aggregate`). A :class:`DatasetStore` writes
each round's samples to one ``.npz`` file, atomically (a temporary name, then a rename), so an
interrupted run keeps every finished round and a rerun collects none of them again.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mybot.agents.atomic_files import atomic_file


@dataclass(frozen=True)
class Samples:
    """Observations (n, d) and their labels (n, 7), or, for anchors of an ensemble, one label
    set per member (members, n, 7)."""

    observations: np.ndarray
    labels: np.ndarray

    def __post_init__(self) -> None:
        if self.labels.shape[-2] != len(self.observations):
            raise ValueError(
                f"{len(self.observations)} observations but {self.labels.shape[-2]} labels"
            )

    def __len__(self) -> int:
        return len(self.observations)


def aggregate(parts: Sequence[Samples]) -> Samples:
    """The samples of ``parts`` stacked in their order (one set of labels each)."""
    if not parts:
        raise ValueError("there are no samples to aggregate")
    return Samples(
        np.concatenate([part.observations for part in parts]),
        np.concatenate([part.labels for part in parts]),
    )


class DatasetStore:
    """A directory of named :class:`Samples` files, each written atomically."""

    def __init__(self, directory: Path | str) -> None:
        self.directory = Path(directory)

    def path(self, name: str) -> Path:
        return self.directory / f"{name}.npz"

    def __contains__(self, name: str) -> bool:
        return self.path(name).is_file()

    def read(self, name: str) -> Samples:
        with np.load(self.path(name)) as stored:
            return Samples(stored["observations"], stored["labels"])

    def summary(self, name: str) -> dict[str, Any]:
        """The summary (JSON data) stored with the samples ``name``."""
        with np.load(self.path(name)) as stored:
            return json.loads(str(stored["summary"]))

    def write(self, name: str, samples: Samples, summary: dict[str, Any] | None = None) -> None:
        """Store ``samples`` as ``name``, with a ``summary`` of how they were collected (JSON
        data), in one file (a reader never sees half of it)."""
        self.directory.mkdir(parents=True, exist_ok=True)
        with atomic_file(self.path(name)) as file:
            np.savez(
                file,
                observations=samples.observations,
                labels=samples.labels,
                summary=json.dumps(summary or {}),
            )
