"""Gymnasium ids of the MyBot arm environments, registered when :mod:`mybot_env` is imported.

``gym.make("mybot_env:MyBotArm-v0")`` works from a fresh interpreter: Gymnasium imports
``mybot_env`` first. No ``max_episode_steps`` is set: each env truncates itself after its own
horizon N, so ``gym.make(..., horizon=100)`` needs no matching TimeLimit.
"""

from gymnasium.envs.registration import register, registry

PAPER_ENV_ID = "MyBotArm-v0"
"""The paper's task: p0 to pN, N = 200, Ts = 0.01 s, the weights of eq. (17)."""
REACH_ENV_ID = "MyBotArmReach-v0"
"""A new reachable start and target, and their reference, at each reset."""

_ENTRY_POINTS = {
    PAPER_ENV_ID: "mybot_env.envs.mybot_arm:MyBotArmEnv",
    REACH_ENV_ID: "mybot_env.envs.mybot_reach:MyBotArmReachEnv",
}

for _env_id, _entry_point in _ENTRY_POINTS.items():
    if _env_id not in registry:
        register(id=_env_id, entry_point=_entry_point)
