"""MuJoCo's C ``mj_step`` for compiled loops: the one adapter below the Python bindings.

numba cannot call ``mujoco.mj_step`` (a Python function); it can call the C function of the
library the bindings load, through ctypes, on the C structs of a ``mujoco.MjModel`` and
``mujoco.MjData``. :func:`native_step` packs the function and the two struct addresses into a
:class:`NativeStep` that a compiled loop calls as ``step.function(step.model, step.data)``; the
step is then MuJoCo's own, bit for bit. The bindings expose the addresses only as their
``_address`` attribute; this module is the one place that reads it.
"""

from __future__ import annotations

import ctypes
from pathlib import Path
from typing import NamedTuple

import mujoco


class NativeStep(NamedTuple):
    """``mj_step(const mjModel*, mjData*)`` and its two arguments, for compiled code."""

    function: ctypes._CFuncPtr
    model: int
    """Address of the model's ``mjModel``."""
    data: int
    """Address of the data's ``mjData``."""


def native_step(model: mujoco.MjModel, data: mujoco.MjData) -> NativeStep:
    """The :class:`NativeStep` of ``model`` and ``data`` (valid while both are alive: keep
    references to them for as long as it is used).

    Raises
    ------
    RuntimeError
        If these bindings do not expose the struct addresses.
    """
    try:
        return NativeStep(_MJ_STEP, int(model._address), int(data._address))
    except AttributeError as error:  # pragma: no cover - another version of the bindings
        raise RuntimeError(
            f"mujoco {mujoco.__version__}'s MjModel/MjData have no _address: the compiled "
            "rollouts of mybot_env.dynamics need the bindings' struct addresses"
        ) from error


def _load_mj_step() -> ctypes._CFuncPtr:
    """``mj_step`` from the ``libmujoco.so*`` beside the bindings."""
    (library,) = sorted(Path(mujoco.__file__).parent.glob("libmujoco.so*"))[-1:] or (None,)
    if library is None:  # pragma: no cover - other platforms name it differently
        raise ImportError(f"no libmujoco.so* beside {mujoco.__file__}")
    function = ctypes.CDLL(str(library)).mj_step
    function.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
    function.restype = None
    return function


_MJ_STEP = _load_mj_step()
