"""What every figure shares: one colour and label per monitor, and the cars' outlines.
Pure numpy (no plotting library): the report's and the simulated study's figures import it."""

from __future__ import annotations

import numpy as np

__all__ = ["MONITOR_STYLE", "car_outline", "monitor_style"]

# Colours and labels of the monitors, in the order figures draw them.
MONITOR_STYLE = {
    "full": ("tab:red", "full"),
    "bayes": ("tab:blue", "Bayesian"),
    "lambda_only": ("tab:purple", "lambda-only"),
    "beta_no_game": ("tab:orange", "beta, no game"),
    "least_conservative": ("tab:green", "least-conservative"),
}


def monitor_style(monitor: str) -> tuple[str, str]:
    """(matplotlib colour, label) of a monitor; grey and its own name for an unknown one."""
    return MONITOR_STYLE.get(monitor, ("0.4", monitor))


def car_outline(
    x: float, y: float, heading_rad: float, length_m: float, width_m: float
) -> np.ndarray:
    """(5, 2) closed outline of a car's oriented rectangle centred at (x, y), m."""
    half = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1], [1, 1]]) * [length_m / 2, width_m / 2]
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    return half @ np.array([[c, s], [-s, c]]) + [x, y]
