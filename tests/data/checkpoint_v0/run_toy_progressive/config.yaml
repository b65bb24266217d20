method: progressive
seed: 0
env:
  id: mlprl/ToyAttitude-v0
  ladder: default
  level_kwargs: null
  tasks: null
  levels:
  - 0
  - 2
  history_length: 8
  max_episode_steps: 50
  kwargs: {}
sac:
  batch_size: 32
  learning_rate: 0.001
  hidden_sizes:
  - 16
  - 16
  gamma: 0.99
  tau: 0.005
  buffer_size: 1000
  learning_starts: 100
  train_freq: 1
  gradient_steps: 1
  init_alpha: 1.0
  autotune_alpha: true
  target_entropy: null
schedule:
  level_steps:
  - 300
  - 200
  filter_steps: 100
  sac_steps: null
  level_seconds: null
  filter_seconds: null
  sac_seconds: null
  wall_budget_s: null
filter:
  bottleneck_dim: 8
  hidden_sizes:
  - 64
  level_gamma: 0.5
  loss_weight: 3000.0
  critic_input_grad: false
progressive:
  residual_init_log_std: -5.0
  residual_critic_warmup: 0.25
  residual_learning_rate: null
  stage_gate_episodes: 0
  critic_input: filtered
  plateau:
    enabled: false
    window: 10
    patience: 20
    min_delta: 0.01
    min_fraction: 0.3
pid:
  tuning_goals_deg:
  - -30.0
  - 15.0
  - 45.0
  search_evaluations: 20
  tuning_level: finest
  direction_band: 0.05
  gains: null
train:
  checkpoint_every_steps: 10000
  keep_checkpoints: 1
  eval_every_steps: 10000
  eval_every_seconds: null
  eval_tasks:
  - 2
  - 18
  eval_level: finest
  log_every_steps: 50
eval:
  suite: jfc21
  level: finest
  stable_tolerance_deg: 1.0
  success_consecutive_steps: 10
  seed: 12345
devices:
  sim_device: cpu
  learner_device: cpu
  sim_threads: 1
  learner_threads: 1
