"""The discrete-time dynamics x_{i+1} = F(x_i, u_i) shared by the environment and the DDP.

State x = [q (7), qdot (7), tau (7)] lives in MuJoCo's (qpos, qvel, act): each joint has an
integrator actuator whose activation is the joint torque. Control u = taudot (7).

One step follows the paper's eqs. (15)-(16): the torque tau_i is held over the step while MuJoCo
integrates q and qdot with RK4 (eq. 6), then tau_{i+1} = tau_i + u_i Ts. We hold it by stepping
with ctrl = 0 (so act is constant inside the RK4 stages) and add u_i Ts to act afterwards. This
is the choice under which the computed-torque reference (Sec. III) is reproduced *exactly* by
rolling out its eq.-(9) controls, so the reference and every optimized trajectory are measured
on the same dynamics. (MuJoCo's own RK4 with ctrl = u would ramp the torque inside the step.)
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numba
import numpy as np

from mybot_env.model import CONTROL_DIM, STATE_DIM
from mybot_env.native_step import NativeStep, native_step


class ControlLaw(NamedTuple):
    """u_i = feedforward_i (+ gains_i (x_i - nominal_states_i) where ``gains`` is not empty),
    clipped into [lower, upper] where they are not empty (the compiled loop's controls)."""

    feedforward: np.ndarray
    """(N, nu)."""
    nominal_states: np.ndarray
    """(N + 1, nx), or any array where ``gains`` is empty."""
    gains: np.ndarray
    """(N, nu, nx), or (0, 0, 0) for open loop."""
    lower: np.ndarray
    """(nu,), or (0,) for no bounds."""
    upper: np.ndarray
    """(nu,), or (0,) for no bounds."""


class StateBuffers(NamedTuple):
    """Views of ``MjData``'s qpos, qvel, act and ctrl."""

    qpos: np.ndarray
    qvel: np.ndarray
    act: np.ndarray
    ctrl: np.ndarray


def get_state(data: mujoco.MjData) -> np.ndarray:
    """The paper's state x = [q, qdot, tau] (21,) of ``data``."""
    return np.concatenate([data.qpos, data.qvel, data.act])


def set_state(data: mujoco.MjData, state: np.ndarray) -> None:
    """Write x = [q, qdot, tau] into ``data`` (time and controls are left as they are)."""
    nq = data.qpos.shape[0]
    data.qpos[:] = state[:nq]
    data.qvel[:] = state[nq : 2 * nq]
    data.act[:] = state[2 * nq :]


def step(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    torque_rate: np.ndarray,
    timestep: float | None = None,
) -> None:
    """Advance ``data`` by one step Ts = model.opt.timestep under torque rate u (eqs. 15-16).

    ``timestep``, where given, must be ``model.opt.timestep``, read once by a caller that steps
    many times (reading it costs about as much as the rest of this function around mj_step).
    """
    data.ctrl.fill(0.0)
    mujoco.mj_step(model, data)
    act = data.act  # a view: ``data.act +=`` would also copy it back through the setter
    act += torque_rate * (model.opt.timestep if timestep is None else timestep)


def rollout(
    model: mujoco.MjModel,
    initial_state: np.ndarray,
    torque_rates: np.ndarray,
    data: mujoco.MjData | None = None,
) -> np.ndarray:
    """States (N+1, 21) reached from ``initial_state`` under controls ``torque_rates`` (N, 7).

    ``data`` (a fresh ``MjData`` by default) is reset first; the N steps of :func:`step` then
    run in one compiled loop around MuJoCo's own ``mj_step``, so the states are bit for bit
    those of calling :func:`step` N times. Bindings that expose no struct addresses
    (:func:`mybot_env.native_step.addresses_exposed`) get the same numbers from a Python loop
    of the loop's compiled parts around ``mujoco.mj_step``.
    """
    initial_state = np.asarray(initial_state, dtype=float)
    torque_rates = np.asarray(torque_rates, dtype=float)
    if initial_state.shape != (STATE_DIM,):
        raise ValueError(f"initial_state has shape {initial_state.shape}, expected ({STATE_DIM},)")
    if torque_rates.ndim != 2 or torque_rates.shape[1] != CONTROL_DIM:
        raise ValueError(
            f"torque_rates has shape {torque_rates.shape}, expected (N, {CONTROL_DIM})"
        )
    states = np.empty((len(torque_rates) + 1, STATE_DIM))
    states[0] = initial_state
    _run(model, data, torque_rates, states, np.empty((0, 0, 0)), states, None)
    return states


def closed_loop_rollout(
    model: mujoco.MjModel,
    data: mujoco.MjData | None,
    nominal_states: np.ndarray,
    feedforward: np.ndarray,
    gains: np.ndarray,
    u_min: np.ndarray | None = None,
    u_max: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """States (N+1, 21) and controls (N, 7) of u_i = feedforward_i + gains_i (x_i - X_i) from
    x_0 = X_0, with X = ``nominal_states`` (N+1, 21), ``gains`` (N, 7, 21) and u_i clipped into
    [``u_min``, ``u_max``] where given: the DDP forward pass (eq. 12's update law).

    As :func:`rollout`: ``data`` is reset first and the steps are :func:`step`'s, in one
    compiled loop around MuJoCo's ``mj_step``. Non-finite states are left for the caller to
    detect (the DDP line search rejects them).

    Raises
    ------
    ValueError
        If the shapes do not fit together: the compiled loop does not check its indices.
    """
    nominal_states = np.asarray(nominal_states, dtype=float)
    feedforward = np.asarray(feedforward, dtype=float)
    gains = np.asarray(gains, dtype=float)
    steps = len(feedforward)
    expected = {
        "nominal_states": (nominal_states.shape, (steps + 1, STATE_DIM)),
        "feedforward": (feedforward.shape, (steps, CONTROL_DIM)),
        "gains": (gains.shape, (steps, CONTROL_DIM, STATE_DIM)),
    }
    for name, (shape, wanted) in expected.items():
        if shape != wanted:
            raise ValueError(
                f"{name} has shape {shape}, expected {wanted} for {steps} steps of feedforward"
            )
    states = np.empty_like(nominal_states)
    states[0] = nominal_states[0]
    bounds = None
    if u_min is not None or u_max is not None:
        bounds = (
            np.broadcast_to(-np.inf if u_min is None else u_min, (CONTROL_DIM,)).astype(float),
            np.broadcast_to(np.inf if u_max is None else u_max, (CONTROL_DIM,)).astype(float),
        )
    controls = _run(model, data, feedforward, nominal_states, gains, states, bounds)
    return states, controls


def _run(
    model: mujoco.MjModel,
    data: mujoco.MjData | None,
    feedforward: np.ndarray,
    nominal_states: np.ndarray,
    gains: np.ndarray,
    states: np.ndarray,
    bounds: tuple[np.ndarray, np.ndarray] | None,
) -> np.ndarray:
    """Reset ``data``, run :func:`_steps` on it into ``states`` (``states[0]`` holds x_0) and
    return the controls (N, nu) it applied."""
    data = mujoco.MjData(model) if data is None else data
    mujoco.mj_resetData(model, data)
    lower, upper = bounds if bounds is not None else (np.empty(0), np.empty(0))
    feedforward = np.ascontiguousarray(feedforward, dtype=float)
    law = ControlLaw(
        feedforward,
        np.ascontiguousarray(nominal_states, dtype=float),
        np.ascontiguousarray(gains, dtype=float),
        lower,
        upper,
    )
    controls = np.empty_like(feedforward)
    buffers = StateBuffers(data.qpos, data.qvel, data.act, data.ctrl)
    timestep = model.opt.timestep
    compiled_step = native_step(model, data)
    if compiled_step is not None:
        _steps(compiled_step, buffers, timestep, law, states, controls)
        return controls
    # bindings without struct addresses: the same compiled steps around mujoco.mj_step
    data.ctrl.fill(0.0)
    for i in range(len(feedforward)):
        _load(buffers, law, states, controls, i)
        mujoco.mj_step(model, data)
        _store(buffers, timestep, states, controls, i)
    return controls


@numba.njit(cache=True)
def _steps(
    mj_step: NativeStep,
    buffers: StateBuffers,
    timestep: float,
    law: ControlLaw,
    states: np.ndarray,
    controls: np.ndarray,
) -> None:
    """x_{i+1} = step(x_i, u_i) for i < N with u_i of ``law``, written into ``states[1:]`` and
    ``controls``: ctrl = 0, then per step :func:`_load`, mj_step, :func:`_store`."""
    ctrl = buffers.ctrl
    for j in range(ctrl.shape[0]):
        ctrl[j] = 0.0
    for i in range(law.feedforward.shape[0]):
        _load(buffers, law, states, controls, i)
        mj_step.function(mj_step.model, mj_step.data)
        _store(buffers, timestep, states, controls, i)


@numba.njit(cache=True)
def _load(
    buffers: StateBuffers, law: ControlLaw, states: np.ndarray, controls: np.ndarray, i: int
) -> None:
    """u_i of ``law`` into ``controls[i]``; x_i = ``states[i]`` into (qpos, qvel, act)."""
    qpos, qvel, act = buffers.qpos, buffers.qvel, buffers.act
    feedforward, nominal_states, gains = law.feedforward, law.nominal_states, law.gains
    lower, upper = law.lower, law.upper
    nu = feedforward.shape[1]
    nq = qpos.shape[0]
    feedback, bounded = gains.shape[0] > 0, lower.shape[0] > 0
    for a in range(nu):
        u = feedforward[i, a]
        if feedback:
            for b in range(states.shape[1]):
                u += gains[i, a, b] * (states[i, b] - nominal_states[i, b])
        if bounded:
            u = min(max(u, lower[a]), upper[a])
        controls[i, a] = u
    for j in range(nq):
        qpos[j] = states[i, j]
        qvel[j] = states[i, nq + j]
        act[j] = states[i, 2 * nq + j]


@numba.njit(cache=True)
def _store(
    buffers: StateBuffers, timestep: float, states: np.ndarray, controls: np.ndarray, i: int
) -> None:
    """x_{i+1} after mj_step into ``states[i + 1]``: (qpos, qvel, act + u_i Ts)."""
    qpos, qvel, act = buffers.qpos, buffers.qvel, buffers.act
    nq = qpos.shape[0]
    for j in range(nq):
        states[i + 1, j] = qpos[j]
        states[i + 1, nq + j] = qvel[j]
        states[i + 1, 2 * nq + j] = act[j] + controls[i, j] * timestep
