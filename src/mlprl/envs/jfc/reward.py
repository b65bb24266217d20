"""Reward of the jet task (paper eq. 12) and the discounted integral error.

    r = r_al + w_a r_a + w_ie r_ie + w_e r_e + w_sm r_sm + w_st r_st
      = 1 - 20 e² - 0.06 I² - 0.002 v² - ||a_t - a_{t-1}||² + 1[|e| < 1°]

with e = goal - angle (rad) after the control step, I_t = γ_ie I_{t-1} + e_t (γ_ie = 0.95, rad),
v the jet speed (m/s) and a the clipped action. Terms are returned signed and weighted, so that
they sum to the reward.
"""

from __future__ import annotations

import numpy as np

from mlprl.envs.jfc.params import RewardParams

REWARD_TERM_NAMES: tuple[str, ...] = (
    "alive",
    "attitude",
    "integral",
    "energy",
    "smooth",
    "stable",
)
"""Keys of ``info["reward_terms"]``."""


def update_integral_error(integral: float, error: float, params: RewardParams) -> float:
    """I_t = γ_ie I_{t-1} + e_t."""
    return params.integral_gamma * integral + error


def reward_terms(
    error_rad: float,
    integral_rad: float,
    jet_speed_m_s: float,
    action: np.ndarray,
    previous_action: np.ndarray,
    params: RewardParams,
) -> dict[str, float]:
    """Signed, weighted reward terms; their sum is the reward."""
    smooth = float(np.sum((np.asarray(action) - np.asarray(previous_action)) ** 2))
    return {
        "alive": params.alive_bonus,
        "attitude": -params.w_attitude * error_rad**2,
        "integral": -params.w_integral * integral_rad**2,
        "energy": -params.w_energy * jet_speed_m_s**2,
        "smooth": -params.w_smooth * smooth,
        "stable": params.stable_bonus if abs(error_rad) < params.stable_band_rad else 0.0,
    }
