# PPO hyperparameters for `mybot train --algo ppo` and for RL Baselines3 Zoo
# (`python -m rl_zoo3.train --algo ppo --env MyBotArm-v0 --gym-packages mybot_env -conf THIS`).
# One entry per bare env id (RL Zoo looks entries up by the id without its `mybot_env:`
# module): policy, n_envs, normalize, n_timesteps, env_kwargs and keywords of
# stable_baselines3.PPO; RL Zoo passes every key it does not handle itself to the SB3 constructor.
# So the project's own keys (behaviour_cloning) live in the `mybot:` section at the
# end, which RL Zoo never reads. Plain yaml only (see mybot.agents.training.hyperparameters).
#
# Action scale: the DDP optimum uses actions of at most 0.06 (SHY) and an action error of 1e-3
# already triples J, so the Gaussian starts narrow instead of SB3's sigma 1, which saturates the
# torque rate and costs about 24 (a random policy).
#
# Fine-tuning a behaviour-cloned policy (measured, BC+DAgger warm start J = 0.00671, DDP optimum
# 0.006675; 20k steps, 1 eval episode): SB3-style settings (lr 3e-4, clip 0.2, sigma 0.05) wreck
# it at the first update (J 0.18 after 2k steps, 0.39 at 20k); these keep it (J 0.0067-0.00674
# at every evaluation over 20k steps):
# - log_std_init -6 (sigma 0.0025): the cloned mean is already within ~1e-3 of the optimal
#   action; sigma 0.05 makes every sampled episode cost ~0.1-1, and the advantages are then
#   about the noise, not the mean.
# - target_kl 0.01 with a small sigma bounds each update's mean shift (KL = da^2 / 2 sigma^2:
#   |da| <~ 3.5e-4), below the ~1e-3 action error that triples J; lr 3e-5, clip_range 0.05.
# - normalize: reward only. Per-step rewards are ~1e-5 near the optimum, so the value loss (and
#   its gradient) is ~1e-10 and the critic never fits; VecNormalize's return scaling fixes the
#   scale. Observations stay raw: statistics fitted to DDP demonstrations make the cloned
#   policy diverge (pose errors vary by ~1e-4 m in them; see agents/behaviour_cloning.py).
# From scratch (warm start none) these settings barely explore: use log_std_init -3 there (no
# setting tried learns from scratch in 50k steps).
MyBotArm-v0: &paper
  policy: MlpPolicy
  n_envs: 4
  normalize:
    norm_obs: false
    norm_reward: true
  n_timesteps: 50000
  n_steps: 512
  batch_size: 256
  n_epochs: 10
  learning_rate: 3.0e-5
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.05
  target_kl: 0.01
  ent_coef: 0.0
  policy_kwargs:
    log_std_init: -6.0
    net_arch: [64, 64]

MyBotArmReach-v0:
  <<: *paper
  n_timesteps: 200000

MyBotArmReach-v1:
  <<: *paper
  n_timesteps: 200000

# The project's own keys per env id: warm starts (`mybot train --warm-start bc|bc+demos`).
mybot:
  MyBotArm-v0: &paper_warm_start
    behaviour_cloning:
      epochs: 100
      batch_size: 64
      learning_rate: 1.0e-3
      dagger_iterations: 6
      dagger_episodes: 2
  MyBotArmReach-v0: *paper_warm_start
  MyBotArmReach-v1: *paper_warm_start
