# Jet flow control on the paper's ladder (250x500 -> 500x1000 -> 1000x2000), for a machine with
# a CUDA GPU: the simulation runs on the GPU and the learner on the CPU, as in the paper
# (Wu et al., ICRA 2024: 0.72 s per control step at 1000x2000 on an RTX 3090, batch 256,
# learning rate 1e-3). Step budgets are our choice (the paper does not list them per stage).
method: progressive
seed: 0
env:
  id: mlprl/JetFlowControl-v0
  ladder: paper
sac:
  batch_size: 256
  learning_rate: 0.001
  learning_starts: 1000
  buffer_size: 1000000
schedule:
  level_steps: [40000, 10000, 10000]
  filter_steps: 3000
train:
  checkpoint_every_steps: 1000
  keep_checkpoints: 3
  eval_every_steps: 5000
  eval_tasks: [2, 6, 10, 14, 18]
pid:
  search_evaluations: 40
devices:
  sim_device: cuda
  learner_device: cpu
  sim_threads: 1
  learner_threads: 4
