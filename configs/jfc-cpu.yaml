# Jet flow control on the `cpu` ladder (64x128 -> 128x256 -> 256x512) for a 2-core machine:
# one core simulates, one trains. Budgets in control steps (our choice: the paper gives no
# per-stage budgets for this ladder); about 2-4 hours for the progressive run.
#   mlprl train configs/jfc-cpu.yaml --set method=sac      # the plain-SAC baseline
method: progressive
seed: 0
env:
  id: mlprl/JetFlowControl-v0
  ladder: cpu
sac:
  batch_size: 256            # paper Table I
  learning_rate: 0.001       # paper Table I
  learning_starts: 1000
  buffer_size: 200000
schedule:
  level_steps: [30000, 8000, 8000]
  filter_steps: 2000
train:
  checkpoint_every_steps: 2000
  eval_every_steps: 2000
  eval_tasks: [2, 6, 10, 14, 18]   # -40, -20, 0, +20, +40 degrees
pid:
  search_evaluations: 40
devices:
  sim_device: cpu
  learner_device: cpu
  sim_threads: 1
  learner_threads: 1
