# SAC hyperparameters for `mybot train --algo sac` and for RL Baselines3 Zoo
# (`python -m rl_zoo3.train --algo sac --env MyBotArm-v0 --gym-packages mybot_env -conf THIS`).
# One entry per bare env id (RL Zoo looks entries up by the id without its `mybot_env:`
# module): policy, n_envs, normalize, n_timesteps, env_kwargs, noise_type/noise_std and
# keywords of stable_baselines3.SAC; RL Zoo passes every key it does not handle itself to
# the SB3 constructor. So the project's own keys (behaviour_cloning, critic_warmup_steps) live
# in the `mybot:` section at the end, which RL Zoo never reads. Plain yaml only (see
# mybot.agents.training.hyperparameters).
#
# normalize: false: VecNormalize statistics fitted to DDP demonstrations make the cloned policy
# diverge (pose errors vary by ~1e-4 m in them; see agents/behaviour_cloning.py). The
# observation's entries are O(1) or smaller in SI units already.
# Fine-tuning a behaviour-cloned actor is NOT solved with these settings (measured with SAC,
# bc+demos, BC+DAgger warm start J = 0.0067): J rises to 3-35 within 1000 steps of actor updates
# with the settings below, and also with any of: critic-only gradient steps for the first 1000
# steps, target_entropy -22 (sigma ~0.01 per joint instead of SB3's -dim(A), which asks for
# sigma ~0.1 and makes alpha grow), ent_coef auto_0.0001, reward normalization
# (normalize: {norm_obs: false, norm_reward: true}), replay_buffer_kwargs
# {handle_timeout_termination: false}, learning_starts 200, learning_rate 1e-4 or 1e-5. Even at
# learning_rate 1e-6 J drifts (0.0067 -> 0.0114 after 1000 actor steps with critic_warmup_steps
# 1000; 0.0118 -> 0.31 by step 2000 without it): critic_warmup_steps helps but is not enough.
# Adam moves each actor weight by ~learning_rate per step whatever the (tiny, noisy) critic
# gradient is, so 1000 steps shift the action by far more than the ~1e-3 that triples J; a fix
# needs a regularized actor update (e.g. a BC term, TD3+BC / AWAC), not a setting. For fine-tuning
# use PPO (ppo.yml), whose KL-bounded updates keep the cloned cost.
MyBotArm-v0: &paper
  policy: MlpPolicy
  n_envs: 1
  normalize: false
  n_timesteps: 50000
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 256
  learning_rate: 3.0e-4
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  ent_coef: auto
  policy_kwargs:
    net_arch: [256, 256]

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
      batch_size: 256  # 4x fewer steps than PPO's 64: the 256x256 actor makes BC slow on CPU
      learning_rate: 1.0e-3
      dagger_iterations: 6
      dagger_episodes: 2
  MyBotArmReach-v0: *paper_warm_start
  MyBotArmReach-v1: *paper_warm_start
