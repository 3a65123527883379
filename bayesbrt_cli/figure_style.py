"""What every figure shares: one colour and label per monitor (the monitors' registry,
``vocab.monitor_specs``), a line style per monitor, the belief's hypothesis colours, the
readers' names of interactions, and the cars' outlines. Pure numpy (no plotting library):
the report's, the HTML report's and the simulated study's figures import it."""

from __future__ import annotations

import numpy as np

from bayesbrt_cli.vocab import ORACLE_MONITOR, Monitor, monitor_names, monitor_spec

__all__ = [
    "MONITOR_LINESTYLE",
    "ORACLE_LABEL",
    "UNKNOWN_COLOUR",
    "beta_colors",
    "car_outline",
    "drawing_order",
    "interaction_title",
    "legend_label",
    "monitor_linestyle",
    "monitor_style",
    "role_color",
]

UNKNOWN_COLOUR = "#666666"  # a monitor no longer registered (read from an older output)

# Line styles, so that monitors that ask for the same box stay apart where lines overlap;
# a monitor not listed (a registered one) draws solid lines.
MONITOR_LINESTYLE = {
    Monitor.FULL: "-",
    Monitor.BAYES: "--",
    Monitor.LAMBDA_ONLY: "-.",
    Monitor.BETA_NO_GAME: ":",
    Monitor.LEAST_CONSERVATIVE: "-",
}

# The oracle is the human's recorded future, not something a robot could run.
ORACLE_LABEL = "oracle (least conservative, not a monitor)"

# The belief's hypotheses keep one colour in every panel, none of them a monitor's.
_ROLE_COLORS = {"leader": "tab:olive", "follower": "tab:cyan"}
_MORE_ROLE_COLORS = ("tab:pink", "tab:brown", "0.55")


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


def monitor_linestyle(monitor: str) -> str:
    """The matplotlib line style of a monitor's lines and outlines; solid for one not listed."""
    return MONITOR_LINESTYLE.get(monitor, "-")


def legend_label(monitor: str) -> str:
    """A monitor's label in a legend: its :func:`monitor_style` label, the oracle's saying
    what it is."""
    return ORACLE_LABEL if monitor == ORACLE_MONITOR else monitor_style(monitor)[1]


def role_color(role: str, index: int) -> str:
    """The colour of the role hypothesis ``role`` (``index``: its place among the roles)."""
    return _ROLE_COLORS.get(role, _MORE_ROLE_COLORS[index % len(_MORE_ROLE_COLORS)])


def beta_colors(n: int) -> list[str]:
    """Grey levels of ``n`` model-confidence hypotheses in ascending beta: light for a noisy
    human (low beta), dark for a rational one."""
    return [str(round(v, 3)) for v in np.linspace(0.8, 0.15, n)] if n > 1 else ["0.4"] * n


def interaction_title(interaction_id: str, scenario: str | None = None) -> str:
    """A reader's name of an interaction: ``<recording>/<case>/<robot>-<human>`` (the
    ingest's ids) reads "<scenario>: robot car <robot>, human car <human> (<recording
    file>, case <case>)"; any other id "interaction <id> (<scenario>)"."""
    parts = str(interaction_id).split("/")
    cars = parts[-1].split("-") if len(parts) >= 4 else []
    if len(cars) == 2 and all(c.lstrip("+").isdigit() for c in cars):
        name = scenario or parts[0]
        recording = "/".join(parts[1:-2])
        return f"{name}: robot car {cars[0]}, human car {cars[1]} ({recording}, case {parts[-2]})"
    return f"interaction {interaction_id}" + (f" ({scenario})" if scenario else "")


def car_outline(
    x: float, y: float, heading_rad: float, length_m: float, width_m: float
) -> np.ndarray:
    """(5, 2) closed outline of a car's oriented rectangle centred at (x, y), m."""
    half = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1], [1, 1]]) * [length_m / 2, width_m / 2]
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    return half @ np.array([[c, s], [-s, c]]) + [x, y]
