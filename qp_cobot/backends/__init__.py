"""Backends: the only way the controller talks to a robot (simulated or real)."""

from .base import Backend, BackendError, JointState, WrenchSample

__all__ = ["Backend", "BackendError", "JointState", "WrenchSample"]
