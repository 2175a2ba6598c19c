"""The robot side of zenform: the formation control law (pure) and the robot process."""

from .law import LawState, ccw, frame, initial_state, rates, step

__all__ = ["LawState", "ccw", "frame", "initial_state", "rates", "step"]
