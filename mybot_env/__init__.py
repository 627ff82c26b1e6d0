"""MyBot 7-DOF humanoid arm: MuJoCo model, kinematics, the paper's reference and cost."""

from mybot_env import (
    numba_cache,  # noqa: F401  (first: before any @numba.njit(cache=True))
    registration,  # noqa: F401  (registers the Gymnasium ids)
)
from mybot_env.cost import CostTerms, TrackingCost, trajectory_cost
from mybot_env.dynamics import get_state, rollout, set_state, step
from mybot_env.inverse_kinematics import InverseKinematicsError, solve_inverse_kinematics
from mybot_env.kinematics import ArmKinematics
from mybot_env.model import CONTROL_DIM, STATE_DIM, load_model, model_path
from mybot_env.reference import ReferenceTrajectory, compute_reference, minimum_jerk_path
from mybot_env.task import CostWeights, Task

__all__ = [
    "CONTROL_DIM",
    "STATE_DIM",
    "ArmKinematics",
    "CostTerms",
    "CostWeights",
    "InverseKinematicsError",
    "ReferenceTrajectory",
    "Task",
    "TrackingCost",
    "compute_reference",
    "get_state",
    "load_model",
    "minimum_jerk_path",
    "model_path",
    "rollout",
    "set_state",
    "solve_inverse_kinematics",
    "step",
    "trajectory_cost",
]
