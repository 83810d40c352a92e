# THE PAPER PRESET. These are the hyperparameters of the reproduction of the DRIQN paper (METHOD.md sections 3
# and 4), kept as they were when the product defaults split from them (sb3-driqn 0.2.0). `sb3-driqn reproduce`
# always reads this folder (its methods are these entries plus each method's own changes), and
# `sb3-driqn train --preset paper` reads it too. A run whose run_config.json names no hyperparams_preset was written
# before the split, and it reads these entries. Never edit them: the runs under results/ and their resume hashes
# depend on them. The product defaults are the files one folder up (sb3_driqn/hyperparams/).
#
# The driqn-qp-only control (sb3_driqn.DRIQN with sb3_driqn.driqn.QP_ONLY_CONTROL) in rl-baselines3-zoo's format.
#
#   python -m sb3_driqn.zoo train --algo driqn-qp-only --env usv_nav/MarineNavNoisy-v0
# or `sb3-driqn train --preset paper --algo driqn-qp-only --env usv_nav/MarineNavNoisy-v0`.
#
# driqn.yml with the two arguments that make the QP the ONLY difference from IQN (iqn.yml):
# body_learning_rate 'learning_rate' (every layer follows IQN's learning rate, no decay to 1e-6) and
# group_batch_size 'split' (batch_size = 32 transitions per step in all, split over the groups, as IQN's batch).

usv_nav/MarineNavNoisy-v0: &navigation
  n_timesteps: !!float 1.5e6
  policy: 'NavigationPolicy'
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
  n_quantiles: 8
  n_target_quantiles: 8
  n_policy_quantiles: 32
  n_cosines: 64
  huber_kappa: 1.0
  group_key: 'noise_group'
  qp_backend: 'exact'
  qp_eta: 1.0
  substitution: 'output_layer'
  body_loss: 'weighted'
  body_grad_scale: 1.0
  body_learning_rate: 'learning_rate'
  group_batch_size: 'split'
  replay_buffer_class: 'GroupedReplayBuffer'
  # eps=1e-8: the original code's Adam (IQN's default became 0.01 / batch_size in issue 14)
  policy_kwargs: "dict(net_arch=[64, 64], optimizer_kwargs=dict(eps=1e-8))"
  env_kwargs:
    noise: ['gaussian', 'poisson']
    level: 0.6

usv_nav/MarineNavNoisy-Level0.6-v0: &fixed_noise
  <<: *navigation
  env_kwargs: {}
usv_nav/MarineNavNoisy-Level0.4-v0: *fixed_noise
usv_nav/MarineNavNoisy-Level0.2-v0: *fixed_noise
usv_nav/MarineNavNoisy-FourTypes0.5-v0: *fixed_noise
# Setting 2 of the DRO study (issue 16): the same hyperparameters; the id fixes the noise.
usv_nav/MarineNavNoisy-RareHard-v0: *fixed_noise

# CartPole has no noise groups: every transition is in group 0 (J = 1), where the control is IQN exactly. IQN's CartPole values (rl-baselines3-zoo's QR-DQN ones).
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
  body_learning_rate: 'learning_rate'
  group_batch_size: 'split'
