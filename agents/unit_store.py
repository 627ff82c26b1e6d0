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
from pathlib import Path
from typing import Any

from mybot.agents.atomic_files import atomic_file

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
            with atomic_file(path) as file:
                file.write((json.dumps(identity, indent=1) + "\n").encode())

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
        with atomic_file(self.directory / f"{name}{UNIT_SUFFIX}") as file:
            file.write((json.dumps(result) + "\n").encode())
