"""poppy_ctrl: optimisation-based leg control for the Poppy humanoid."""

__version__ = "0.1.0"
