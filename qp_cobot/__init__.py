"""qp_cobot: hand-guidable, force-aware robot arms; every control law a task in one QP."""

__version__ = "0.1.0"
