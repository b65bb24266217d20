# Bring your own environment (docs/custom-env.md): the pendulum of examples/custom_env.py, named
# by its module:Class entry point, two levels coarse -> fine (1 Euler substep + lagged sensor,
# then 10 substeps). Run from the repository root (the module is imported relative to it):
#   mlprl train configs/custom-example.yaml
method: progressive
seed: 0
env:
  id: examples.custom_env:LaggedPendulum
  level_kwargs:
    - {substeps: 1, sensor_lag: 1}
    - {substeps: 10, sensor_lag: 0}
  max_episode_steps: 100
  tasks:                       # goal angles in radians; with info["angle"] -> Table II metrics
    - {options: {goal: -0.5}}
    - {options: {goal: 0.0}}
    - {options: {goal: 0.5}}
sac:
  batch_size: 64
  hidden_sizes: [64, 64]
  learning_starts: 200
schedule:
  level_steps: [1500, 800]
  filter_steps: 300
train:
  checkpoint_every_steps: 500
  eval_every_steps: 500
