"""Local planning: the dynamic window approach with a dynamic-obstacle critic."""

from rovernav.control.dwa import DWAConfig, DWAResult, RobotLimits, RobotState, dwa_step

__all__ = ["DWAConfig", "DWAResult", "RobotLimits", "RobotState", "dwa_step"]
