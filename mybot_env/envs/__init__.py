"""The Gymnasium environments: the paper's task and random reaches (ids: mybot_env.registration)."""

from mybot_env.envs.mybot_arm import MyBotArmEnv
from mybot_env.envs.mybot_reach import MyBotArmReachEnv

__all__ = ["MyBotArmEnv", "MyBotArmReachEnv"]
