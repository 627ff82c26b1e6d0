"""The Gymnasium environments: the paper task, random reaches, via-point reaches (ids:
mybot_env.registration), and the perturbed plant any of them can step."""

from mybot_env.envs.mybot_arm import MyBotArmEnv
from mybot_env.envs.mybot_reach import MyBotArmReachEnv, MyBotArmReachPortableEnv
from mybot_env.envs.mybot_via_point import MyBotArmViaPointEnv, MyBotArmViaPointPortableEnv
from mybot_env.envs.perturbed_plant import PlantPerturbation

__all__ = [
    "MyBotArmEnv",
    "MyBotArmReachEnv",
    "MyBotArmReachPortableEnv",
    "MyBotArmViaPointEnv",
    "MyBotArmViaPointPortableEnv",
    "PlantPerturbation",
]
