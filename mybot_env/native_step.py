"""MuJoCo's C functions for compiled code: the one adapter below the Python bindings.

numba cannot call ``mujoco.mj_step`` (a Python function); it can call the C function of the
library the bindings load on the C structs of a ``mujoco.MjModel`` and ``mujoco.MjData``; the
step is then MuJoCo's own, bit for bit. Two ways in:

- :func:`native_step` packs ``mj_step`` (a ctypes function) and the two struct addresses into a
  :class:`NativeStep` that a compiled loop calls as ``step.function(step.model, step.data)``;
- :data:`MJ_STEP` and :data:`MJ_KINEMATICS` are the plain addresses of ``mj_step`` and
  ``mj_kinematics``, which compiled code calls with :func:`call_native` on the addresses of
  :func:`struct_address`. Integers cross into compiled code for next to nothing, where a ctypes
  function costs microseconds per call: the way for a kernel called once per env step.

The bindings expose the struct addresses only as their ``_address`` attribute; this module is
the one place that reads it. Bindings without it (another mujoco version) still run everything:
:func:`addresses_exposed` and :func:`native_step` tell the callers so (with one
:class:`PythonStepWarning` per process), and they step through ``mujoco.mj_step`` and
``mujoco.mj_kinematics`` from Python instead, the very same C functions.
"""

from __future__ import annotations

import ctypes
import warnings
from pathlib import Path
from typing import NamedTuple

import mujoco
from llvmlite import ir
from numba import types
from numba.extending import intrinsic


class NativeStep(NamedTuple):
    """``mj_step(const mjModel*, mjData*)`` and its two arguments, for compiled code."""

    function: ctypes._CFuncPtr
    model: int
    """Address of the model's ``mjModel``."""
    data: int
    """Address of the data's ``mjData``."""


class PythonStepWarning(RuntimeWarning):
    """The compiled kernels step MuJoCo from Python, slower (the same numbers): these bindings
    do not expose the struct addresses that compiled code calls ``mj_step`` on."""


def native_step(model: mujoco.MjModel, data: mujoco.MjData) -> NativeStep | None:
    """The :class:`NativeStep` of ``model`` and ``data`` (valid while both are alive: keep
    references to them for as long as it is used), or None where these bindings do not expose
    the struct addresses (:func:`addresses_exposed`): the caller then calls ``mujoco.mj_step``.
    """
    if not addresses_exposed(data):
        return None
    return NativeStep(_MJ_STEP, struct_address(model), struct_address(data))


def addresses_exposed(struct: mujoco.MjModel | mujoco.MjData) -> bool:
    """Whether these bindings expose the address of ``struct``'s C struct (and so of every
    ``MjModel`` and ``MjData``). Where they do not, the first call in a process issues a
    :class:`PythonStepWarning`: the caller steps MuJoCo from Python instead."""
    global _warned
    try:
        struct_address(struct)
    except RuntimeError as error:
        if not _warned:
            _warned = True
            warnings.warn(
                f"{error}, so env.step and the rollouts of mybot_env.dynamics call "
                "mujoco.mj_step and mujoco.mj_kinematics from Python between their compiled "
                "parts: the same numbers, slower (a few Python calls per step)",
                PythonStepWarning,
                stacklevel=2,
            )
        return False
    return True


def struct_address(struct: mujoco.MjModel | mujoco.MjData) -> int:
    """Address of the C ``mjModel`` or ``mjData`` of ``struct`` (valid while it is alive).

    Raises
    ------
    RuntimeError
        If these bindings do not expose the struct addresses.
    """
    try:
        return int(struct._address)
    except AttributeError as error:
        raise RuntimeError(
            f"mujoco {mujoco.__version__}'s MjModel/MjData have no _address: the compiled "
            "kernels of mybot_env need the bindings' struct addresses"
        ) from error


@intrinsic
def call_native(typingctx, function, model, data):
    """Compiled code only: call the C function ``void f(const mjModel*, mjData*)`` at address
    ``function`` (:data:`MJ_STEP`, :data:`MJ_KINEMATICS`) on the structs at ``model`` and
    ``data`` (:func:`struct_address`)."""
    if not all(isinstance(argument, types.Integer) for argument in (function, model, data)):
        return None

    def codegen(context, builder, signature, arguments):
        pointer = ir.IntType(8).as_pointer()
        function_type = ir.FunctionType(ir.VoidType(), [pointer, pointer])
        address, model_address, data_address = arguments
        builder.call(
            builder.inttoptr(address, function_type.as_pointer()),
            [builder.inttoptr(model_address, pointer), builder.inttoptr(data_address, pointer)],
        )
        return context.get_dummy_value()

    return types.void(function, model, data), codegen


def _load_library() -> ctypes.CDLL:
    """The ``libmujoco.so*`` beside the bindings (the very library they run on)."""
    (library,) = sorted(Path(mujoco.__file__).parent.glob("libmujoco.so*"))[-1:] or (None,)
    if library is None:  # pragma: no cover - other platforms name it differently
        raise ImportError(f"no libmujoco.so* beside {mujoco.__file__}")
    return ctypes.CDLL(str(library))


def _model_data_function(library: ctypes.CDLL, name: str) -> ctypes._CFuncPtr:
    """``void name(const mjModel*, mjData*)`` of ``library`` as a ctypes function."""
    function = getattr(library, name)
    function.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
    function.restype = None
    return function


_warned = False
"""Whether :func:`addresses_exposed` has warned in this process."""
_LIBRARY = _load_library()
_MJ_STEP = _model_data_function(_LIBRARY, "mj_step")
MJ_STEP: int = ctypes.cast(_MJ_STEP, ctypes.c_void_p).value
"""Address of ``mj_step``, for :func:`call_native`."""
MJ_KINEMATICS: int = ctypes.cast(
    _model_data_function(_LIBRARY, "mj_kinematics"), ctypes.c_void_p
).value
"""Address of ``mj_kinematics``, for :func:`call_native`."""
