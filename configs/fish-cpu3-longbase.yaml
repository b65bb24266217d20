# Fish cruising, the `cpu3` experiment with a five times longer base stage on MuJoCo's level 0
# (100000 instead of 20000 control steps; every other setting as configs/fish-cpu3.yaml). Why: at
# the end of configs/fish-cpu3.yaml's 20000-step base stage (seed 0) the base policy reached all
# eight 1-BL targets of ring16 on level 0 itself and none of the 2-BL ones (success 0.50, 0.17-0.28
# m short), but 1 of 4 targets at 50 cells/m; a longer stage on the cheap level is where the
# method says the policy should be learnt (docs/results.md, fish section).
method: progressive
seed: 0
env:
  id: mlprl/FishCruising-v0
  ladder: cpu3
  max_episode_steps: 100       # 20 s; FishGym's episodes: 10 s (the registration's 50)
  kwargs:
    task_set: ring16           # training targets; FishGym trains on `cruise` (2 m ahead)
sac:
  batch_size: 256
  learning_rate: 0.001
  learning_starts: 1000
schedule:
  level_steps: [100000, 6000, 2700]
  filter_steps: 300            # each filter stage; the first (at 25 cells/m) is cheap
  sac_steps: 5200
progressive:
  residual_gate_episodes: 0    # 2 x 10 episodes of 20 s at 50 cells/m cost ~20 min, half the stage
train:
  checkpoint_every_steps: 500  # 6 min at 50 cells/m; SIGTERM/SIGINT also write one
  eval_every_steps: 0          # stage ends, plus every 900 s of training (below)
  eval_every_seconds: 1800     # each periodic evaluation: up to 4 x 100 steps at 50 cells/m, ~5 min
  eval_tasks: [0, 2, 12, 14]   # 1 BL ahead, 1 BL left, 2 BL behind, 2 BL right
eval:
  suite: ring16
devices:
  sim_device: cpu
  learner_device: cpu
  sim_threads: 1
  learner_threads: 1
