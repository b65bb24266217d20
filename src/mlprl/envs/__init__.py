"""Gymnasium environments with resolution levels.

Importing ``mlprl.envs`` registers the environment ids below; entry points are strings, so
nothing heavy is imported until an environment is made.
"""

from gymnasium.envs.registration import register, registry

_ENVS = {
    "mlprl/JetFlowControl-v0": dict(
        entry_point="mlprl.envs.jfc.env:JetFlowControlEnv", max_episode_steps=200
    ),
    "mlprl/FishCruising-v0": dict(
        entry_point="mlprl.envs.fish.env:FishCruisingEnv", max_episode_steps=50
    ),
    "mlprl/ToyAttitude-v0": dict(
        entry_point="mlprl.envs.toy:ToyAttitudeEnv", max_episode_steps=200
    ),
}

for _env_id, _kwargs in _ENVS.items():
    if _env_id not in registry:
        register(id=_env_id, **_kwargs)
