"""The closed-loop simulated study (Tian et al. 2022, Sec. VI; docs/simulate.md):
scenes, simulated humans, the robot's planner and safety filter, the loop, a row's
initial conditions through it (study) and the tables (tables). The numerical modules
(scenes, humans, robot, loop, tables) are pure numpy/JAX; ``stages.simulate`` reads and
writes files."""

from bayesbrt_cli.simulate.humans import HumanType, human_type
from bayesbrt_cli.simulate.loop import Interaction, run_interaction
from bayesbrt_cli.simulate.scenes import Scene, make_scene
from bayesbrt_cli.vocab import HUMAN_KINDS, SCENES, SIM_MONITORS

__all__ = [
    "HUMAN_KINDS",
    "SCENES",
    "SIM_MONITORS",
    "HumanType",
    "Interaction",
    "Scene",
    "human_type",
    "make_scene",
    "run_interaction",
]
