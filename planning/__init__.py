"""The MyBot reach written as a DDP problem: the arm's step and the shared cost (eq. 7) as a
:class:`~mybot.optimizers.problem.TrajectoryProblem`, its derivatives (finite differences and
compiled analytic ones), the solver presets, the coarse warm start and :func:`plan`.

The generic solver it feeds lives in :mod:`mybot.optimizers` and knows nothing of the arm.
"""

from mybot_env import numba_cache  # noqa: F401  (a writable numba cache for the kernels here)
