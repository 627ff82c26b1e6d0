"""Trajectory optimizers: a generic DDP/iLQR solver and the MyBot arm written as its problem."""

from mybot_env import numba_cache  # noqa: F401  (a writable numba cache for the kernels here)
