# Jet flow control on the `tiny` ladder (32x64 -> 64x128): a few minutes on one CPU core.
# A smoke-scale run of the whole pipeline on the real fluid task, not a converged policy.
#   mlprl train configs/jfc-tiny.yaml
method: progressive
seed: 0
env:
  id: mlprl/JetFlowControl-v0
  ladder: tiny
  max_episode_steps: 100     # 1 s of physical time per episode
sac:
  batch_size: 128
  hidden_sizes: [128, 128]
  learning_starts: 300
schedule:
  level_steps: [1500, 1000]  # base stage at 32x64, residual stage at 64x128
  filter_steps: 300
train:
  checkpoint_every_steps: 500
  eval_every_steps: 500
  eval_tasks: [2, 10, 18]    # -40, 0, +40 degrees
pid:
  search_evaluations: 16
  tuning_goals_deg: [-30.0, 20.0]
devices:
  sim_threads: 1
  learner_threads: 1
