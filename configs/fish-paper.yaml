# Fish cruising on the paper's two resolutions (50 -> 100 cells per metre, 100^3 at the finest),
# simulation on a CUDA GPU, learner on the CPU. Step budgets are our choice.
method: progressive
seed: 0
env:
  id: mlprl/FishCruising-v0
  ladder: paper
sac:
  batch_size: 256
  learning_rate: 0.001
  learning_starts: 1000
schedule:
  level_steps: [20000, 10000]
  filter_steps: 2000
train:
  checkpoint_every_steps: 1000
  eval_every_steps: 2000
  eval_tasks: [0, 2, 6, 8]
eval:
  suite: ring16
devices:
  sim_device: cuda
  learner_device: cpu
  learner_threads: 4
