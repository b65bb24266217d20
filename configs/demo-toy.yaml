# A one-minute version of `mlprl demo` on the toy task (for tests and trying the pipeline):
#   mlprl demo --config configs/demo-toy.yaml --minutes 1 --out reports/demo-toy
demo:
  minutes: 1
  methods: [progressive, sac, pid]
  parallel: 2
  startup_s: 8
  report_s: 8
  min_train_s: 3
  periodic_evals: 3
  fallbacks:
    - name: toy levels 0 -> 1
      set: ["env.levels=[0,1]"]
experiment:
  env:
    id: mlprl/ToyAttitude-v0
    ladder: default
    levels: [0, 2]
    max_episode_steps: 60
  sac:
    batch_size: 32
    hidden_sizes: [32, 32]
    learning_starts: 100
  train:
    eval_tasks: [2, 18]
    keep_checkpoints: 1
  pid:
    search_evaluations: 4
    tuning_goals_deg: [20.0]
