# `mlprl demo` (the README's first command): progressive SAC vs plain SAC with equal training
# wall time, plus the PID baseline, on the jet task's `cpu` ladder reduced to two levels,
# 64x128 -> 256x512: the finest level costs far more per control step than a SAC update, so
# training at the coarse level saves real time (the report shows the split). The planner measures
# this machine's costs first and sizes the budgets to end in about `minutes`.
demo:
  minutes: 15
  methods: [progressive, sac, pid]
  parallel: 2            # two concurrent training processes, one core each
  base_share: 0.6        # progressive: share of the training time at 64x128
  filter_share: 0.08     # progressive: filter stage at 256x512 (the rest: residual stage)
  periodic_evals: 5
  snapshot_task: "25"
  # If 64x128 -> 256x512 does not fit the minutes on this machine (a slow simulation),
  # fall back to 64x128 -> 128x256; the report says which ladder ran and why.
  level_choices: [[0, 2], [0, 1]]
experiment:
  env:
    id: mlprl/JetFlowControl-v0
    ladder: cpu
    levels: [0, 2]
    max_episode_steps: 100     # 1 s of physical time per episode (training and evaluation)
  sac:
    batch_size: 256
    learning_rate: 0.001
    hidden_sizes: [256, 256]
    learning_starts: 300
  train:
    eval_tasks: [2, 10, 18]    # -40, 0, +40 degrees
    keep_checkpoints: 1
  pid:
    search_evaluations: 12
    tuning_goals_deg: [-30.0, 20.0]
