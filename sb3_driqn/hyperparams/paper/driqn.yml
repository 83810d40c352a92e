# THE PAPER PRESET. These are the hyperparameters of the reproduction of the DRIQN paper (METHOD.md sections 3
# and 4), kept as they were when the product defaults split from them (sb3-driqn 0.2.0). `sb3-driqn reproduce`
# always reads this folder (its methods are these entries plus each method's own changes), and
# `sb3-driqn train --preset paper` reads it too. A run whose run_config.json names no hyperparams_preset was written
# before the split, and it reads these entries. Never edit them: the runs under results/ and their resume hashes
# depend on them. The product defaults are the files one folder up (sb3_driqn/hyperparams/).
#
# DRIQN (sb3_driqn.DRIQN) hyperparameters in rl-baselines3-zoo's format.
#
#   python -m sb3_driqn.zoo train --algo driqn --env usv_nav/MarineNavNoisy-v0 --env-kwargs level:0.4
# or `sb3-driqn train --preset paper --algo driqn --env usv_nav/MarineNavNoisy-v0` (same files, without rl_zoo3).
#
# Navigation entries: IQN's original hyperparameters (METHOD.md section 3; see iqn.yml) plus DRIQN's
# (METHOD.md section 4): a replay buffer partitioned by info["noise_group"], one mini-batch of batch_size
# transitions per group, the simplex QP solved exactly (eta = 1; closed form for J = 2; qp_backend: 'cvxpy', the
# paper's tool, gives the same answer to ~1e-7), output-layer gradient substitution, the other layers trained on
# the lambda-weighted loss with their learning rate decaying linearly from 1e-4 to 1e-6 (body_learning_rate
# 'paper_decay'; DRIQN's own default since 0.2.0 is 'learning_rate', the whole network at learning_rate),
# 1.5e6 steps (paper protocol).
#
# DRIQN-W (whole-network substitution, the paper's Table 3 ablation) is this file with one override:
#   python -m sb3_driqn.zoo train --algo driqn --env usv_nav/MarineNavNoisy-v0 -params "substitution:'whole_network'"
#   sb3-driqn train --algo driqn --env usv_nav/MarineNavNoisy-v0 --hyperparams substitution:whole_network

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
  body_learning_rate: 'paper_decay'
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

# CartPole has no noise groups: every transition is in group 0 (J = 1), where DRIQN with its default
# body_learning_rate ('learning_rate') reduces to IQN. IQN's CartPole values (rl-baselines3-zoo's QR-DQN ones).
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
