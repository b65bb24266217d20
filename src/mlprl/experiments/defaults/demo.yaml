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
  min_train_s: 60        # smallest training budget per learning method worth a report
  useful_train_s: 180    # the first variant leaving this much training per method runs
  # Cheaper variants, tried in order when the one above does not fit `minutes` on this machine
  # (a slow CPU) with `useful_train_s` of training per method; each `set` applies to the
  # experiment below. If none leaves `useful_train_s`, the first that fits at all runs; if not
  # even the last fits, the demo runs the last anyway and says by how many minutes it exceeds
  # its target and why.
  fallbacks:
    - name: cpu ladder 64x128 -> 128x256
      set: ["env.levels=[0,1]"]
    - name: cpu ladder 64x128 -> 128x256, 11 evaluation tasks, 128-unit networks
      set: ["env.levels=[0,1]", "eval.suite=jfc11", "train.eval_tasks=[1,5,9]",
            "sac.hidden_sizes=[128,128]", "sac.batch_size=128", "demo.periodic_evals=3",
            "pid.search_evaluations=8"]
    - name: tiny ladder 32x64 -> 64x128
      set: ["env.ladder=tiny", "env.levels=[0,1]"]
    - name: tiny ladder, 11 evaluation tasks, 128-unit networks
      set: ["env.ladder=tiny", "env.levels=[0,1]", "eval.suite=jfc11",
            "train.eval_tasks=[1,5,9]", "sac.hidden_sizes=[128,128]", "sac.batch_size=128"]
    - name: tiny ladder, 11 evaluation tasks, 64-unit networks, 60-step episodes
      set: ["env.ladder=tiny", "env.levels=[0,1]", "eval.suite=jfc11",
            "train.eval_tasks=[1,5,9]", "sac.hidden_sizes=[64,64]", "sac.batch_size=64",
            "env.max_episode_steps=60", "pid.search_evaluations=6", "demo.periodic_evals=3"]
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
  progressive:
    # the gate after the residual stage (20 episodes at the fine level, about 90 s here) is
    # training time the 15-minute budget cannot spare; the planner would take it out of the
    # residual stage (demo_plan.residual_gate_seconds) if it were on
    residual_gate_episodes: 0
  pid:
    search_evaluations: 12
    tuning_goals_deg: [-30.0, 20.0]
