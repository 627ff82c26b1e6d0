"""Finished work units on disk, so that an interrupted run resumes where it stopped.

A :class:`ResultStore` is a directory of JSON files, one per finished unit, each written
atomically (to a temporary name, then renamed), so a run stopped at any moment leaves every
finished unit readable and no half-written one. ``identity.json`` describes what the units
compute (the policy, the split, ...); a store made for something else is refused rather than
mixed in. The driver process alone writes here (:mod:`mybot.agents.parallel`: the workers
return their results).
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

IDENTITY_FILE = "identity.json"
UNIT_SUFFIX = ".json"


class ResultStore:
    """The finished units of one computation, described by ``identity`` (JSON data).

    Raises
    ------
    ValueError
        If ``directory`` already holds the units of another identity.
    """

    def __init__(self, directory: Path | str, identity: dict[str, Any]) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        identity = json.loads(json.dumps(identity))  # as read back
        path = self.directory / IDENTITY_FILE
        if path.is_file():
            stored = json.loads(path.read_text())
            if stored != identity:
                raise ValueError(
                    f"{self.directory} holds the finished units of {stored}, not of {identity}: "
                    "use another output directory, or delete it to start over"
                )
        else:
            _atomic_write(path, json.dumps(identity, indent=1) + "\n")

    def names(self) -> set[str]:
        """The names of the finished units."""
        return {
            path.name.removesuffix(UNIT_SUFFIX)
            for path in self.directory.glob(f"*{UNIT_SUFFIX}")
            if path.name != IDENTITY_FILE
        }

    def read(self, name: str) -> Any:
        """The result of the finished unit ``name``."""
        return json.loads((self.directory / f"{name}{UNIT_SUFFIX}").read_text())

    def write(self, name: str, result: Any) -> None:
        """Store the result (JSON data) of unit ``name``, atomically."""
        _atomic_write(self.directory / f"{name}{UNIT_SUFFIX}", json.dumps(result) + "\n")


def _atomic_write(path: Path, text: str) -> None:
    with tempfile.NamedTemporaryFile(
        "w", dir=path.parent, prefix=".", suffix=".tmp", delete=False
    ) as file:
        file.write(text)
    os.replace(file.name, path)
