# PPO from scratch on the reach family, the baseline of `mybot finetune`'s table: RL Baselines3
# Zoo's tuned PPO hyperparameters for Reacher-v2 (rl_zoo3/hyperparams/ppo.yml), the MuJoCo task
# closest to this one (an arm that brings its hand to a random target), unchanged, on the
# reference-residual observation and action of the fine-tuned policy (zero action = the
# reference), at its budget of 300,000 env steps.
#
#   mybot train --algo ppo --env MyBotArmReach-v1 --config experiments/configs/ppo-reach-scratch.yml \
#     --warm-start none --out runs/ppo-scratch
#
# Not the small-step settings of ppo.yml, which keep a warm start and barely explore.
MyBotArmReach-v0: &reach_scratch
  policy: MlpPolicy
  n_envs: 1
  normalize: true
  n_timesteps: 300000
  env_kwargs:
    reference_residual: true
  batch_size: 32
  n_steps: 512
  gamma: 0.9
  learning_rate: 0.000104019
  ent_coef: 7.52585e-08
  clip_range: 0.3
  n_epochs: 5
  gae_lambda: 1.0
  max_grad_norm: 0.9
  vf_coef: 0.950368

MyBotArmReach-v1: *reach_scratch
