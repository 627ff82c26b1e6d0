"""Fill numba's cache with the kernels of ``mybot reference``, ``ddp`` and ``reproduce``.

``python -m mybot.experiments.warm_up`` (``make install`` runs it right after pip) solves the
tiny problem of :func:`mybot.experiments.paper_experiment.warm_up` with both solver presets:
that computes a reference and runs one iteration of each preset, which calls every kernel the
three verbs call, with the signatures they call it with. numba compiles each one
(``cache=True``) into its cache, so the verbs' first run loads them instead of compiling them.
Where the cache already holds them it only loads them, so running it again is quick. The verbs
do not need it: each compiles whatever the cache lacks on its first call. numba keys a cache
entry by its source file, so after a source file changes its kernels compile again, here or on
a verb's first run.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable
from types import ModuleType
from typing import get_args

from numba.core.dispatcher import Dispatcher

from mybot.experiments.paper_experiment import Preset, warm_up
from mybot_env.model import load_model
from mybot_env.task import Task

PACKAGES = ("mybot_env", "mybot")
"""The packages whose numba kernels :func:`kernel_counts` counts."""


def project_kernels(modules: Iterable[ModuleType]) -> list[Dispatcher]:
    """The distinct numba kernels defined in the project's packages among ``modules``."""
    kernels: dict[int, Dispatcher] = {}
    for module in modules:
        for value in vars(module).values():
            if isinstance(value, Dispatcher) and value.py_func.__module__.split(".")[0] in PACKAGES:
                kernels[id(value)] = value
    return list(kernels.values())


def kernel_counts() -> tuple[int, int]:
    """Signatures of the project's kernels (compiled here, loaded from numba's cache) so far.

    A kernel loaded from the cache brings the kernels it calls inside its own machine code, so
    a run on a warm cache loads fewer signatures than a cold one compiles.
    """
    compiled = loaded = 0
    for kernel in project_kernels(list(sys.modules.values())):
        compiled += len(kernel.stats.cache_misses)
        loaded += len(kernel.stats.cache_hits)
    return compiled, loaded


def main() -> int:
    """Entry point of ``python -m mybot.experiments.warm_up``: warm up, print one line."""
    start = time.perf_counter()
    task = Task.paper()
    warm_up(load_model(timestep=task.timestep), task, get_args(Preset))
    compiled, loaded = kernel_counts()
    print(
        f"numba warm-up of mybot reference, ddp and reproduce: {compiled} kernel signatures "
        f"compiled, {loaded} loaded from numba's cache, {time.perf_counter() - start:.1f} s"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
