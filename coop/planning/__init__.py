"""The planners and what they share.

The problem (:class:`Scenario`), the settings, the task stack of Section IV.A, Algorithm 2
(:class:`IterativePlanner`), the two-stage baseline, the closed loop, the record of a run and
its metrics.
"""

from coop.planning.closed_loop import (
    ClosedLoop,
    HoldResult,
    LoopReference,
    LoopStep,
    PlantState,
)
from coop.planning.force_reference import (
    ForceReference,
    GraspForceReference,
    LoadEstimator,
    SqueezeReference,
)
from coop.planning.iterative import (
    IterativePlanner,
    Progress,
)
from coop.planning.metrics import (
    Metrics,
    compute_metrics,
)
from coop.planning.recording import (
    PlantMonitor,
    StateMeasures,
    StepRecord,
    TrajectoryRecorder,
)
from coop.planning.scenario import (
    START_CLOSURE_TOLERANCE,
    Scenario,
    make_scenario,
)
from coop.planning.settings import (
    PlannerSettings,
)
from coop.planning.stack import (
    PlanningStack,
    PlanStep,
)
from coop.planning.tilt import (
    TipTiltTask,
)
from coop.planning.trajectory import (
    RUN_STATUSES,
    RunStop,
    Stopwatch,
    Trajectory,
)
from coop.planning.two_stage import (
    Round,
    TwoStagePlanner,
    TwoStageResult,
)

__all__ = [
    "ClosedLoop",
    "ForceReference",
    "GraspForceReference",
    "HoldResult",
    "IterativePlanner",
    "LoadEstimator",
    "LoopReference",
    "LoopStep",
    "Metrics",
    "PlanStep",
    "PlannerSettings",
    "PlanningStack",
    "PlantMonitor",
    "PlantState",
    "Progress",
    "RUN_STATUSES",
    "Round",
    "RunStop",
    "START_CLOSURE_TOLERANCE",
    "Scenario",
    "SqueezeReference",
    "StateMeasures",
    "StepRecord",
    "Stopwatch",
    "TipTiltTask",
    "Trajectory",
    "TrajectoryRecorder",
    "TwoStagePlanner",
    "TwoStageResult",
    "compute_metrics",
    "make_scenario",
]
