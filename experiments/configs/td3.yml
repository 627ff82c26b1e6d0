# TD3 hyperparameters for `mybot train --algo td3`, RL Zoo style: one entry per env id.
# Keys: policy, n_envs, normalize (VecNormalize), n_timesteps, env_kwargs, behaviour_cloning,
# noise_type/noise_std, and any keyword of stable_baselines3.TD3 (see agents/training.py).
#
# normalize: false: VecNormalize statistics fitted to DDP demonstrations make the cloned policy
# diverge (pose errors vary by ~1e-4 m in them; see agents/behaviour_cloning.py). The
# observation's entries are O(1) or smaller in SI units already.
mybot_env:MyBotArm-v0: &paper
  policy: MlpPolicy
  n_envs: 1
  normalize: false
  n_timesteps: 50000
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 256
  learning_rate: 1.0e-3
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  noise_type: normal
  noise_std: 0.01
  policy_kwargs:
    net_arch: [256, 256]
  behaviour_cloning:
    epochs: 100
    batch_size: 64
    learning_rate: 1.0e-3
    dagger_iterations: 6
    dagger_episodes: 2

mybot_env:MyBotArmReach-v0:
  <<: *paper
  n_timesteps: 200000
