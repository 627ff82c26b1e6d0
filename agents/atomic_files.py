"""Files replaced whole: a reader finds the old contents or the new ones, never half of them."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO


@contextmanager
def atomic_file(path: Path | str) -> Iterator[IO[bytes]]:
    """A temporary file beside ``path``, open for binary writing, that is renamed to ``path``
    once the ``with`` block ends."""
    path = Path(path)
    with tempfile.NamedTemporaryFile(
        dir=path.parent, prefix=".", suffix=".tmp", delete=False
    ) as file:
        yield file
    os.replace(file.name, path)


def write_text(path: Path | str, text: str) -> None:
    """Replace ``path`` whole with ``text`` (:func:`atomic_file`)."""
    with atomic_file(path) as file:
        file.write(text.encode())
