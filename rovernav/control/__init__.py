"""Local planning: the dynamic window approach with a dynamic-obstacle critic, path following
and recoveries."""

from rovernav.control.dwa import DWAConfig, DWAResult, RobotLimits, RobotState, dwa_step, evaluate_samples
from rovernav.control.follow import FollowState, PathFollower
from rovernav.control.local import Command, LocalController, RecoveryConfig

__all__ = ["Command", "DWAConfig", "DWAResult", "FollowState", "LocalController", "PathFollower",
           "RecoveryConfig", "RobotLimits", "RobotState", "dwa_step", "evaluate_samples"]
