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

import mujoco
import numpy as np

from mybot_env.model import CONTROL_DIM, STATE_DIM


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
    """States (N+1, 21) reached from ``initial_state`` under controls ``torque_rates`` (N, 7)."""
    initial_state = np.asarray(initial_state, dtype=float)
    torque_rates = np.asarray(torque_rates, dtype=float)
    if initial_state.shape != (STATE_DIM,):
        raise ValueError(f"initial_state has shape {initial_state.shape}, expected ({STATE_DIM},)")
    if torque_rates.ndim != 2 or torque_rates.shape[1] != CONTROL_DIM:
        raise ValueError(
            f"torque_rates has shape {torque_rates.shape}, expected (N, {CONTROL_DIM})"
        )
    data = mujoco.MjData(model) if data is None else data
    mujoco.mj_resetData(model, data)
    set_state(data, initial_state)
    states = np.empty((len(torque_rates) + 1, STATE_DIM))
    states[0] = initial_state
    timestep = model.opt.timestep
    for i, u in enumerate(torque_rates):
        step(model, data, u, timestep)
        states[i + 1] = get_state(data)
    return states
