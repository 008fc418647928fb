"""Typed errors of rovernav. Every error carries a one-line, operator-readable message."""

from __future__ import annotations


class RovernavError(Exception):
    """Base class of every error rovernav raises on purpose."""


class MapError(RovernavError):
    """A map file could not be loaded: names the file and the problem."""

    def __init__(self, path: object, problem: str) -> None:
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class MapFileNotFound(MapError):
    """The map file (or the image a YAML names) does not exist."""


class MapFormatError(MapError):
    """The map file exists but its content is malformed or unsupported."""


class PlanningError(RovernavError):
    """A planning request cannot be served; the message says why."""


class OutOfMap(PlanningError):
    """A start or goal lies outside the map."""


class InObstacle(PlanningError):
    """A start or goal lies inside an (inflated) obstacle."""


class NoPath(PlanningError):
    """No collision-free path connects start and goal."""
