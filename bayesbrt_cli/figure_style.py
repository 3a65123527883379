"""What every figure shares: one colour and label per monitor (the monitors' registry,
``vocab.monitor_specs``), and the cars' outlines. Pure numpy (no plotting library): the
report's and the simulated study's figures import it."""

from __future__ import annotations

import numpy as np

from bayesbrt_cli.vocab import monitor_names, monitor_spec

__all__ = ["UNKNOWN_COLOUR", "car_outline", "drawing_order", "monitor_style"]

UNKNOWN_COLOUR = "#666666"  # a monitor no longer registered (read from an older output)


def monitor_style(monitor: str) -> tuple[str, str]:
    """(colour "#rrggbb", label) of a registered monitor; grey and its own name for an
    unknown one."""
    try:
        spec = monitor_spec(monitor)
    except ValueError:
        return UNKNOWN_COLOUR, monitor
    return spec.colour, spec.label


def drawing_order(monitors) -> list[str]:
    """The registered ``monitors`` among those given, in the order figures draw them (the
    registry's)."""
    present = set(monitors)
    return [m for m in monitor_names() if m in present]


def car_outline(
    x: float, y: float, heading_rad: float, length_m: float, width_m: float
) -> np.ndarray:
    """(5, 2) closed outline of a car's oriented rectangle centred at (x, y), m."""
    half = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1], [1, 1]]) * [length_m / 2, width_m / 2]
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    return half @ np.array([[c, s], [-s, c]]) + [x, y]
