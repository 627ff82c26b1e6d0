"""Files as data, so that a work unit can take them to a worker and bring others back.

A worker of a Ray cluster may run on a node that does not see the driver's filesystem:
:func:`read_files` turns files into a ``{relative path: bytes}`` mapping that travels with a
unit (or its result), and :func:`write_files` puts such a mapping into a directory, each file
atomically.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterable, Mapping
from pathlib import Path

Files = dict[str, bytes]
"""Relative POSIX path -> contents."""


def read_files(directory: Path | str, names: Iterable[str] | None = None) -> Files:
    """The contents of ``names`` (relative paths; those missing are left out) under
    ``directory``, or of every file below it (None)."""
    directory = Path(directory)
    if names is None:
        paths = sorted(path for path in directory.rglob("*") if path.is_file())
    else:
        paths = [directory / name for name in names if (directory / name).is_file()]
    return {path.relative_to(directory).as_posix(): path.read_bytes() for path in paths}


def write_files(files: Mapping[str, bytes], directory: Path | str) -> Path:
    """Write ``files`` under ``directory`` (created as needed); returns ``directory``.

    Raises
    ------
    ValueError
        For a path that is absolute or leaves ``directory`` (``..``).
    """
    directory = Path(directory)
    for name, contents in files.items():
        relative = Path(name)
        if relative.is_absolute() or ".." in relative.parts:
            raise ValueError(f"a shipped file must stay inside its directory, got {name!r}")
        path = directory / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path.parent, suffix=".tmp", delete=False) as file:
            file.write(contents)
        os.replace(file.name, path)
    return directory
