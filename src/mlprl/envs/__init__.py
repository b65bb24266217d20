"""Gymnasium environments with resolution levels.

Importing ``mlprl.envs`` registers the ids of :data:`mlprl.envs.registration.ENV_SPECS`
(``mlprl/JetFlowControl-v0``, ``mlprl/FishCruising-v0``, ``mlprl/ToyAttitude-v0``); entry points
are strings, so nothing heavy is imported until an environment is made. Without importing this
package first, prefix the id with it: ``gymnasium.make("mlprl.envs:mlprl/ToyAttitude-v0")``.
"""

from mlprl.envs.registration import ENV_SPECS, register_envs

__all__ = ["ENV_SPECS", "register_envs"]

register_envs()
