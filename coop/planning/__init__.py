"""The planners and what they share.

The problem (:class:`Scenario`), the task stack of Section IV.A, Algorithm 2
(:class:`IterativePlanner`), the two-stage baseline, the closed loop, the record of a run and
its metrics.
"""

from coop.planning.closed_loop import (
    ClosedLoop,
    HoldResult,
    LoopStep,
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
)
from coop.planning.scenario import (
    Scenario,
)
from coop.planning.stack import (
    ForceReference,
    PlannerSettings,
    PlanningStack,
)
from coop.planning.trajectory import (
    Trajectory,
    TrajectoryRecorder,
)
from coop.planning.two_stage import (
    Round,
    TwoStagePlanner,
    TwoStageResult,
)

__all__ = [
    "ClosedLoop",
    "ForceReference",
    "HoldResult",
    "IterativePlanner",
    "LoopStep",
    "Metrics",
    "PlannerSettings",
    "PlanningStack",
    "PlantMonitor",
    "Progress",
    "Round",
    "Scenario",
    "Trajectory",
    "TrajectoryRecorder",
    "TwoStagePlanner",
    "TwoStageResult",
    "compute_metrics",
]
