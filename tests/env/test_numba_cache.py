"""numba compiles the kernels once per machine: a second ``mybot ddp`` compiles nothing.

Runs the command twice in a fresh ``NUMBA_CACHE_DIR`` (subprocesses, so each starts cold):
the first fills the cache, the second only loads it, so no cache file is added or rewritten.
Likewise after ``python -m mybot.experiments.warm_up`` (what ``make install`` runs) in a fresh
cache, the warm-up again, ``mybot reference`` and ``mybot ddp`` add or rewrite no cache file.
Each first run compiles every kernel (tens of seconds), hence the slow marker.
"""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # every kernel compiled cold in a subprocess


def cache_files(folder: Path) -> dict[str, tuple[int, int]]:
    """numba's index (.nbi) and data (.nbc) files with their modification time and size."""
    return {
        str(path.relative_to(folder)): (path.stat().st_mtime_ns, path.stat().st_size)
        for suffix in ("*.nbi", "*.nbc")
        for path in folder.rglob(suffix)
    }


def test_a_second_run_loads_every_kernel_from_the_cache(tmp_path):
    cache = tmp_path / "numba-cache"
    env = os.environ | {"NUMBA_CACHE_DIR": str(cache), "MUJOCO_GL": "egl"}
    command = [sys.executable, "-m", "mybot.experiments.cli", "ddp", "--out", str(tmp_path)]
    first = subprocess.run(command, env=env, capture_output=True, text=True, check=True).stdout
    filled = cache_files(cache)
    # numba's folders are named after the source folder: mybot_env's kinematics, cost and
    # dynamics, and the solver's backward sweep and derivative kernels (optimizers/)
    folders = {Path(name).parts[0].rsplit("_", 1)[0] for name in filled}
    assert folders >= {"mybot_env", "optimizers"}
    assert sum(name.endswith(".nbi") for name in filled) >= 10
    second = subprocess.run(command, env=env, capture_output=True, text=True, check=True).stdout
    assert cache_files(cache) == filled  # nothing compiled, nothing rewritten
    for output in (first, second):
        assert "numba compilation / cache load (warm-up, excluded from solver times)" in output


def test_after_the_warm_up_the_core_verbs_compile_nothing(tmp_path):
    cache = tmp_path / "numba-cache"
    env = os.environ | {"NUMBA_CACHE_DIR": str(cache), "MUJOCO_GL": "egl"}
    warm_up = [sys.executable, "-m", "mybot.experiments.warm_up"]
    cold = subprocess.run(warm_up, env=env, capture_output=True, text=True, check=True).stdout
    filled = cache_files(cache)
    assert sum(name.endswith(".nbi") for name in filled) >= 10
    warm = subprocess.run(warm_up, env=env, capture_output=True, text=True, check=True).stdout
    for verb in ("reference", "ddp"):
        command = [sys.executable, "-m", "mybot.experiments.cli", verb, "--out", str(tmp_path)]
        subprocess.run(command, env=env, capture_output=True, text=True, check=True)
    assert cache_files(cache) == filled  # the warm-up again and both verbs only loaded
    compiled = [int(re.search(r"(\d+) kernel signatures compiled", out)[1]) for out in (cold, warm)]
    assert compiled[0] >= 10 and compiled[1] == 0
    assert len(cold.splitlines()) == len(warm.splitlines()) == 1
