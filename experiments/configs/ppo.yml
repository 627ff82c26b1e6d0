# PPO hyperparameters for `mybot train --algo ppo`, RL Zoo style: one entry per env id.
# Keys: policy, n_envs, normalize (VecNormalize), n_timesteps, env_kwargs, behaviour_cloning,
# and any keyword of stable_baselines3.PPO (see agents/training.py). Plain yaml only.
#
# Action scale: the DDP optimum uses actions of at most 0.06 (SHY) and an action error of 1e-3
# already triples J, so the Gaussian starts narrow (log_std_init -3: sigma 0.05) instead of
# SB3's sigma 1, which saturates the torque rate and costs about 24 (a random policy).
#
# normalize: false: VecNormalize statistics fitted to DDP demonstrations make the cloned policy
# diverge (pose errors vary by ~1e-4 m in them; see agents/behaviour_cloning.py). The
# observation's entries are O(1) or smaller in SI units already.
mybot_env:MyBotArm-v0: &paper
  policy: MlpPolicy
  n_envs: 4
  normalize: false
  n_timesteps: 50000
  n_steps: 512
  batch_size: 256
  n_epochs: 10
  learning_rate: 3.0e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs:
    log_std_init: -3.0
    net_arch: [64, 64]
  behaviour_cloning:
    epochs: 100
    batch_size: 64
    learning_rate: 1.0e-3
    dagger_iterations: 6
    dagger_episodes: 2

mybot_env:MyBotArmReach-v0:
  <<: *paper
  n_timesteps: 200000
