# Toy attitude task (mlprl/ToyAttitude-v0): a jet-steered cylinder in a viscous gap resolved on a
# 1-D radial grid of 16 / 32 / 64 cells. Seconds per run on one core; for trying the pipeline.
#   mlprl train configs/toy.yaml --set method=sac
method: progressive
seed: 0
env:
  id: mlprl/ToyAttitude-v0
  ladder: default
  levels: [0, 2]
  max_episode_steps: 100
sac:
  batch_size: 64
  hidden_sizes: [64, 64]
  learning_starts: 200
schedule:
  level_steps: [1500, 1000]
  filter_steps: 300
train:
  checkpoint_every_steps: 500
  eval_every_steps: 500
  log_every_steps: 50
pid:
  search_evaluations: 20
