"""The passivity-based switching tracking controller of Morărescu & Brogliato [MB08]
(INRIA RR-6483, 2008), for planar n-link arms and m frictionless walls, compiled into the
simulator's loop. Imports only numpy/scipy/numba and :mod:`sim`.
"""

# ruff: noqa: E402
from pathlib import Path as _Path

from sim._cache import purge_stale as _purge_stale

# our kernels inline sim's: a change in sim/ must invalidate our numba cache too
_purge_stale(_Path(__file__).parent, depends_on=[_Path(__file__).parent.parent / "sim"])

from controllers.closed_loop import (ClosedLoopResult, TrackingController,
                                     TransitionTimeoutError, run_closed_loop)
from controllers.config import CircleReference, ControllerConfig
from controllers.coordinates import PaperCoordinates
from controllers.phases import Phase, SwitchingState, next_phase, transition_overdue
from controllers.task import TaskSchedule, TaskTolerances, task_metrics

__all__ = ["CircleReference", "ControllerConfig", "TrackingController", "ClosedLoopResult",
           "run_closed_loop", "TransitionTimeoutError", "PaperCoordinates", "Phase",
           "SwitchingState", "next_phase", "transition_overdue", "TaskSchedule",
           "TaskTolerances", "task_metrics"]
