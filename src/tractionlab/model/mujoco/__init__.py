"""A high-fidelity plant in MuJoCo: the robot and a three-dimensional leg, winches, sensors, delays.

Importing this package does not import MuJoCo (the parameters, the ``[plant]`` table and the MJCF
text need none); building a :class:`MujocoPlant` does, and needs ``pip install "tractionlab[mujoco]"``.
"""

from tractionlab.model.mujoco.mjcf import LegSegments, MjcfModel, build_mjcf, leg_segments
from tractionlab.model.mujoco.params import (
    CableParameters,
    DelayParameters,
    EncoderParameters,
    Integrator,
    LegModel,
    LegParameters,
    LoadCellParameters,
    PlantParameters,
    RateEstimate,
    RateParameters,
    SpineParameters,
    WinchParameters,
    plant_parameters_from_dict,
)
from tractionlab.model.mujoco.plant import Home, MujocoPlant, PlantState, SensorReading, TruePose
from tractionlab.model.mujoco.vector import MujocoRobotPlant

__all__ = [
    "CableParameters",
    "DelayParameters",
    "EncoderParameters",
    "Home",
    "Integrator",
    "LegModel",
    "LegParameters",
    "LegSegments",
    "LoadCellParameters",
    "MjcfModel",
    "MujocoPlant",
    "MujocoRobotPlant",
    "PlantParameters",
    "PlantState",
    "RateEstimate",
    "RateParameters",
    "SensorReading",
    "SpineParameters",
    "TruePose",
    "WinchParameters",
    "build_mjcf",
    "leg_segments",
    "plant_parameters_from_dict",
]
