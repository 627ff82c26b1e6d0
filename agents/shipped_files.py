"""Files as data, so that a work unit can take them to a worker and bring others back.

A worker of a Ray cluster may run on a node that does not see the driver's filesystem:
:func:`read_files` turns files into a ``{relative path: bytes}`` mapping that travels with a
unit (or its result), and :func:`write_files` puts such a mapping into a directory, each file
atomically; :func:`replace_directory` swaps a whole directory for such a mapping.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterable, Mapping
from pathlib import Path

from mybot.agents.atomic_files import atomic_file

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
        with atomic_file(path) as file:
            file.write(contents)
    return directory


def replace_directory(files: Mapping[str, bytes], directory: Path | str) -> Path:
    """Make ``directory`` hold exactly ``files``: they are written into a hidden sibling, which
    then takes the old directory's place by renames (a reader sees the old or the new one)."""
    directory = Path(directory)
    directory.parent.mkdir(parents=True, exist_ok=True)
    fresh = Path(tempfile.mkdtemp(prefix=f".{directory.name}-", dir=directory.parent))
    write_files(files, fresh)
    if directory.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{directory.name}-old-", dir=directory.parent))
        os.replace(directory, old / "previous")
        os.replace(fresh, directory)
        shutil.rmtree(old)
    else:
        os.replace(fresh, directory)
    return directory
