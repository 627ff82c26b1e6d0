"""Where numba keeps the compiled kernels (``@numba.njit(cache=True)``) of an install.

numba caches a kernel beside its source (``__pycache__``) or, where that folder is not
writable (a read-only site-packages), in the user's cache folder (``~/.cache/numba``). Where
neither is writable numba refuses to compile a ``cache=True`` function at all (a RuntimeError
at import). :func:`ensure_writable_cache` leaves numba's own choice alone whenever it works and
otherwise points ``NUMBA_CACHE_DIR`` at a per-user folder in the temporary directory, so
that importing the package never fails for want of a cache. A ``NUMBA_CACHE_DIR`` set by the
user always wins. Importing this module applies it to the installed packages (``mybot_env``
and ``mybot.*`` share one site-packages); ``mybot_env`` and ``mybot.optimizers`` import it
before their first kernel.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numba
from numba.misc.appdirs import AppDirs


def _writable(folder: Path) -> bool:
    """numba's own test: the folder can be created and a file written in it."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=folder).close()
    except OSError:
        return False
    return True


def ensure_writable_cache(package_dir: Path) -> Path | None:
    """Make sure numba can cache the kernels of ``package_dir``; the folder chosen, if any.

    Returns None where numba's own choice works (``NUMBA_CACHE_DIR`` set, the package's
    ``__pycache__`` or the user cache folder writable); otherwise sets ``NUMBA_CACHE_DIR``
    (for this process and its children) to a writable fallback and returns it.
    """
    if numba.config.CACHE_DIR:
        return None
    user_wide = Path(AppDirs(appname="numba", appauthor=False).user_cache_dir)
    if _writable(package_dir / "__pycache__") or _writable(user_wide):
        return None
    user = getattr(os, "getuid", lambda: "user")()
    fallback = Path(tempfile.gettempdir()) / f"numba-cache-{user}"
    if not _writable(fallback):
        raise RuntimeError(
            f"numba cannot cache compiled kernels: neither {package_dir / '__pycache__'}, "
            f"{user_wide} nor {fallback} is writable; set NUMBA_CACHE_DIR to a writable folder"
        )
    os.environ["NUMBA_CACHE_DIR"] = str(fallback)
    numba.config.CACHE_DIR = str(fallback)
    return fallback


FALLBACK = ensure_writable_cache(Path(__file__).parent)
"""The folder chosen at import where numba's own choice would fail, else None."""
