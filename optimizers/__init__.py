"""A generic DDP/iLQR trajectory optimizer: problem interface, backward pass, line search,
regularization, options and results. The MyBot arm's problem lives in :mod:`mybot.planning`."""

from mybot_env import numba_cache  # noqa: F401  (a writable numba cache for the kernels here)
