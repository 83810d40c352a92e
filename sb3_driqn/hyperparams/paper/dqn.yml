# THE PAPER PRESET. These are the hyperparameters of the reproduction of the DRIQN paper (METHOD.md sections 3
# and 4), kept as they were when the product defaults split from them (sb3-driqn 0.2.0). `sb3-driqn reproduce`
# always reads this folder (its methods are these entries plus each method's own changes), and
# `sb3-driqn train --preset paper` reads it too. A run whose run_config.json names no hyperparams_preset was written
# before the split, and it reads these entries. Never edit them: the runs under results/ and their resume hashes
# depend on them. The product defaults are the files one folder up (sb3_driqn/hyperparams/).
#
# DQN (Stable-Baselines3) hyperparameters in rl-baselines3-zoo's format, shipped with sb3-driqn.
#
# Use them through sb3-driqn's rl_zoo3 entry point, which registers the names these entries use
# (NavigationFeaturesExtractor) and the usv_nav environments:
#   python -m sb3_driqn.zoo train --algo dqn --env usv_nav/MarineNavNoisy-v0 -conf sb3_driqn/hyperparams/paper/dqn.yml
# or `sb3-driqn train --preset paper --algo dqn --env usv_nav/MarineNavNoisy-v0` (same files, without rl_zoo3).
#
# Navigation entries: the original agent's hyperparameters (METHOD.md section 3, Lin et al. 2023) with the
# same network width as IQN (original encoder 2/2/22 -> 16/16/176, then 64, 64), 1.5e6 steps (paper protocol).

# Noise given as env_kwargs (change the level with --env-kwargs level:0.4).
usv_nav/MarineNavNoisy-v0: &navigation
  n_timesteps: !!float 1.5e6
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-4
  buffer_size: 1000000
  learning_starts: 10000
  batch_size: 32
  tau: 1.0
  gamma: 0.99
  train_freq: 4
  gradient_steps: 1
  target_update_interval: 10000
  exploration_fraction: 0.1
  exploration_initial_eps: 1.0
  exploration_final_eps: 0.05
  max_grad_norm: 0.5
  policy_kwargs: "dict(features_extractor_class=NavigationFeaturesExtractor, net_arch=[64, 64])"
  env_kwargs:
    noise: ['gaussian', 'poisson']
    level: 0.6

# The presets whose id fixes the noise (Table 1 levels, Table 2 four types).
usv_nav/MarineNavNoisy-Level0.6-v0: &fixed_noise
  <<: *navigation
  env_kwargs: {}
usv_nav/MarineNavNoisy-Level0.4-v0: *fixed_noise
usv_nav/MarineNavNoisy-Level0.2-v0: *fixed_noise
usv_nav/MarineNavNoisy-FourTypes0.5-v0: *fixed_noise
# Setting 2 of the DRO study (issue 16): the same hyperparameters; the id fixes the noise.
usv_nav/MarineNavNoisy-RareHard-v0: *fixed_noise
# Without noise.
usv_nav/MarineNav-v0: *fixed_noise
usv_nav/MarineNavOriginal-v0: *fixed_noise

# rl-baselines3-zoo's tuned DQN values for CartPole.
CartPole-v1:
  n_timesteps: !!float 5e4
  policy: 'MlpPolicy'
  learning_rate: !!float 2.3e-3
  batch_size: 64
  buffer_size: 100000
  learning_starts: 1000
  gamma: 0.99
  target_update_interval: 10
  train_freq: 256
  gradient_steps: 128
  exploration_fraction: 0.16
  exploration_final_eps: 0.04
  policy_kwargs: "dict(net_arch=[256, 256])"
