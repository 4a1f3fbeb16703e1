"""tractionlab: model, iterative learning control and safety for cable-driven traction robots.

The whole public API is re-exported here; modules whose names start with ``_`` are private.
Conventions: SI units and radians inside, arrays time- or batch-leading.
"""

from tractionlab._units import deg, to_deg
from tractionlab._validation import InfeasibleError, KinematicsError, ValidationError
from tractionlab.dynamics import Disturbance, LegPlant, PlantTrajectory
from tractionlab.ilc import (
    CILC,
    PID,
    Controller,
    ControlStep,
    Feedback,
    FeedbackLinearization,
    FeedbackStep,
    GeneralFeedback,
    LearningGuard,
    LearningMemory,
    LinearFeedback,
    NoFeedback,
    RampGain,
    TrialState,
)
from tractionlab.patient import Patient
from tractionlab.robot import (
    AnthropometryWarning,
    ForwardKinematics,
    Leg,
    Robot,
    SingularityReport,
    TensionDistribution,
)

__version__ = "0.1.0"

__all__ = [
    "CILC",
    "PID",
    "AnthropometryWarning",
    "ControlStep",
    "Controller",
    "Disturbance",
    "Feedback",
    "FeedbackLinearization",
    "FeedbackStep",
    "ForwardKinematics",
    "GeneralFeedback",
    "InfeasibleError",
    "KinematicsError",
    "LearningGuard",
    "LearningMemory",
    "Leg",
    "LegPlant",
    "LinearFeedback",
    "NoFeedback",
    "Patient",
    "PlantTrajectory",
    "RampGain",
    "Robot",
    "SingularityReport",
    "TensionDistribution",
    "TrialState",
    "ValidationError",
    "__version__",
    "deg",
    "to_deg",
]
