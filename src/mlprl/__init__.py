"""mlprl: multi-level progressive reinforcement learning for control in physical simulations.

Layers (imports point downward only):

- ``mlprl.lbm``: lattice Boltzmann fluid solver (numpy oracle, numba CPU and CUDA kernels).
- ``mlprl.bodies``: rigid and articulated bodies and their coupling to the fluid.
- ``mlprl.envs``: Gymnasium environments with resolution levels.
- ``mlprl.rl``: SAC, state filters, multi-level policy, progressive trainer, baselines.
- ``mlprl.experiments``: task suites, evaluation metrics, reports.
"""

from mlprl.jitcache import refresh_stale_caches

__version__ = "0.1.0"

refresh_stale_caches()  # numba kernel caches built from other sources are dropped (see jitcache)
