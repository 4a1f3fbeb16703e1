"""tractionlab: model, iterative learning control and safety for cable-driven traction robots.

The whole public API is re-exported here; modules whose names start with ``_`` are private.
Conventions: SI units and radians inside, arrays time- or batch-leading.
"""

from tractionlab._units import deg, to_deg
from tractionlab._validation import InfeasibleError, KinematicsError, ValidationError
from tractionlab.dynamics import Disturbance, LegPlant, PlantTrajectory
from tractionlab.force import (
    Actuators,
    ForceController,
    LoadCell,
    SpineModel,
    TractionRun,
    leg_axial_load,
    simulate_traction,
)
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
from tractionlab.prescription import Prescription, load_prescription, parse_prescription
from tractionlab.robot import (
    AnthropometryWarning,
    ForwardKinematics,
    Leg,
    Robot,
    SingularityReport,
    TensionDistribution,
)
from tractionlab.safety import (
    Command,
    Measurement,
    SafetyEvent,
    SafetyLimits,
    Supervisor,
    SupervisorOutput,
    SupervisorState,
)
from tractionlab.session import (
    CheckReport,
    Fault,
    SessionRecord,
    TrialRecord,
    check_prescription,
    run_session,
)
from tractionlab.traction import (
    TRACTION_MODES,
    ConstantTraction,
    HarmonicTraction,
    IntermittentTraction,
    StepTraction,
    TractionProfile,
    traction_profile_from_dict,
)
from tractionlab.workspace import (
    AnchorRanking,
    WrenchDemand,
    WrenchWorkspace,
    demand_margin,
    rank_anchor_placements,
    symmetric_anchor_grid,
    wrench_workspace,
)

__version__ = "0.1.0"

__all__ = [
    "CILC",
    "PID",
    "TRACTION_MODES",
    "Actuators",
    "AnchorRanking",
    "AnthropometryWarning",
    "CheckReport",
    "Command",
    "ConstantTraction",
    "ControlStep",
    "Controller",
    "Disturbance",
    "Fault",
    "Feedback",
    "FeedbackLinearization",
    "FeedbackStep",
    "ForceController",
    "ForwardKinematics",
    "GeneralFeedback",
    "HarmonicTraction",
    "InfeasibleError",
    "IntermittentTraction",
    "KinematicsError",
    "LearningGuard",
    "LearningMemory",
    "Leg",
    "LegPlant",
    "LinearFeedback",
    "LoadCell",
    "Measurement",
    "NoFeedback",
    "Patient",
    "PlantTrajectory",
    "Prescription",
    "RampGain",
    "Robot",
    "SafetyEvent",
    "SafetyLimits",
    "SessionRecord",
    "SingularityReport",
    "SpineModel",
    "StepTraction",
    "Supervisor",
    "SupervisorOutput",
    "SupervisorState",
    "TensionDistribution",
    "TractionProfile",
    "TractionRun",
    "TrialRecord",
    "TrialState",
    "ValidationError",
    "WrenchDemand",
    "WrenchWorkspace",
    "__version__",
    "check_prescription",
    "deg",
    "demand_margin",
    "leg_axial_load",
    "load_prescription",
    "parse_prescription",
    "rank_anchor_placements",
    "run_session",
    "simulate_traction",
    "symmetric_anchor_grid",
    "to_deg",
    "traction_profile_from_dict",
    "wrench_workspace",
]
