"""Gymnasium ids of the MyBot arm environments, registered when :mod:`mybot_env` is imported.

``gym.make("mybot_env:MyBotArm-v0")`` works from a fresh interpreter: Gymnasium imports
``mybot_env`` first; after ``import mybot_env`` the bare ids (``gym.make("MyBotArm-v0")``) work
too. Each id declares ``max_episode_steps`` equal to its task's horizon N, the step at which the
env truncates itself. An env made with ``horizon=H`` truncates itself at H; give ``gym.make``
``max_episode_steps=H`` as well, so the spec and its ``TimeLimit`` agree with the env.

The paper and reach ids take the env's keywords plus ``reference_residual=True`` (and
``residual_scale``), which wraps the env in
:class:`mybot_env.envs.reference_residual.ReferenceResidual`: residual torque rates on top of
the reference's own feedforward, with it and the joint-space reference error observed. Without
the keyword ``gym.make`` returns the env class itself.
"""

from gymnasium.envs.registration import register, registry

from mybot_env.task import Task

PAPER_ENV_ID = "MyBotArm-v0"
"""The paper's task: p0 to pN, N = 200, Ts = 0.01 s, the weights of eq. (17)."""
REACH_ENV_ID = "MyBotArmReach-v0"
"""A new reachable start and target, and their reference, at each reset."""
PORTABLE_REACH_ENV_ID = "MyBotArmReach-v1"
"""v0's reaches with each IK ending at the posture nearest its seed, free of its round-off."""
VIA_POINT_ENV_ID = "MyBotArmViaPoint-v0"
"""A new start, target and 1 to 3 via points, and their reference, at each reset."""
PORTABLE_VIA_POINT_ENV_ID = "MyBotArmViaPoint-v1"
"""v0's via-point tasks, each IK ending at the posture nearest its seed, free of its round-off."""

_ENTRY_POINTS = {
    PAPER_ENV_ID: "mybot_env.envs.reference_residual:make_paper_env",
    REACH_ENV_ID: "mybot_env.envs.reference_residual:make_reach_env",
    PORTABLE_REACH_ENV_ID: "mybot_env.envs.reference_residual:make_portable_reach_env",
    VIA_POINT_ENV_ID: "mybot_env.envs.mybot_via_point:MyBotArmViaPointEnv",
    PORTABLE_VIA_POINT_ENV_ID: "mybot_env.envs.mybot_via_point:MyBotArmViaPointPortableEnv",
}

HORIZON = Task.paper().horizon
"""N of the ids' tasks (200 steps), their ``max_episode_steps``."""

for _env_id, _entry_point in _ENTRY_POINTS.items():
    if _env_id not in registry:
        register(id=_env_id, entry_point=_entry_point, max_episode_steps=HORIZON)
