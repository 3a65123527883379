"""The closed-loop simulated study (Tian et al. 2022, Sec. VI; docs/simulate.md):
scenes, simulated humans, the robot's planner and safety filter, the loop. The numerical
modules (scenes, humans, robot, loop) are pure numpy/JAX; ``stage`` reads and writes files."""

from bayesbrt_cli.simulate.humans import HUMANS, HumanType, human_type
from bayesbrt_cli.simulate.loop import SIM_MONITORS, Interaction, run_interaction
from bayesbrt_cli.simulate.scenes import SCENES, Scene, make_scene

__all__ = [
    "HUMANS",
    "SCENES",
    "SIM_MONITORS",
    "HumanType",
    "Interaction",
    "Scene",
    "human_type",
    "make_scene",
    "run_interaction",
]
