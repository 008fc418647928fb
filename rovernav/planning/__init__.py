"""Global planning: classic and improved A*, polyline optimization, path metrics."""

from rovernav.planning.astar import (PLANNERS, PlannerConfig, PlanningMap, PlanResult,
                                     obstacle_vertices, optimize_polyline, plan)
from rovernav.planning.metrics import min_clearance, path_length, path_metrics, turning

__all__ = ["PLANNERS", "PlannerConfig", "PlanningMap", "PlanResult", "plan", "optimize_polyline",
           "obstacle_vertices", "path_metrics", "path_length", "turning", "min_clearance"]
