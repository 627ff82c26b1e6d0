"""Loading the MyBot arm's MuJoCo model from the packaged MJCF."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import mujoco

from mybot_env.arm_parameters import JOINT_NAMES

MODEL_FILENAME = "mybot_arm.xml"
END_EFFECTOR_SITE = "end_effector"
STATE_DIM = 21
"""x = [q (7), qdot (7), tau (7)] (paper Sec. IV)."""
CONTROL_DIM = 7
"""u = taudot (7), the rate of joint-torque change."""


def model_path() -> Path:
    """Absolute path of the MJCF file, from any working directory.

    An installed distribution ships ``assets/`` as the package ``mybot_env.assets``; a source
    checkout used without installing (``python -m pytest`` from the repository root) has it
    beside ``mybot_env/``.
    """
    try:
        return Path(str(resources.files("mybot_env.assets").joinpath(MODEL_FILENAME)))
    except ModuleNotFoundError:
        return Path(__file__).resolve().parent.parent / "assets" / MODEL_FILENAME


def load_model(timestep: float | None = None) -> mujoco.MjModel:
    """Load the arm model.

    Parameters
    ----------
    timestep:
        Integration step Ts in seconds; ``None`` keeps the MJCF's 0.01 s (Table II).
    """
    model = mujoco.MjModel.from_xml_path(str(model_path()))
    # MuJoCo would silently reset a diverging simulation to the zero posture; we want the
    # divergence to show (the environment flags it, the DDP line search rejects the trial).
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET
    if timestep is not None:
        if not timestep > 0:
            raise ValueError(f"timestep must be positive, got {timestep!r}")
        model.opt.timestep = timestep
    names = tuple(model.joint(j).name for j in range(model.njnt))
    if names != JOINT_NAMES:
        raise RuntimeError(f"{model_path()} has joints {names}, expected {JOINT_NAMES}")
    return model
