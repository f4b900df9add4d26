"""The project's exceptions: one root, a few specific kinds."""

from __future__ import annotations

__all__ = [
    "ConfigError",
    "EvidenceError",
    "ModelError",
    "PepperPomdpError",
    "PolicyError",
]


class PepperPomdpError(Exception):
    """Root of every error this project raises on purpose.

    The command line prints the message of one of these and exits non-zero;
    anything else is a bug and keeps its traceback.
    """


class ModelError(PepperPomdpError):
    """Raised when a model file cannot be read, parsed or validated."""


class EvidenceError(PepperPomdpError):
    """Raised when a turn's evidence does not fit the model (unknown modality or value)."""


class PolicyError(PepperPomdpError):
    """Raised when a policy file is unreadable or was trained for another model."""


class ConfigError(PepperPomdpError):
    """Raised when a service or bridge configuration is invalid."""
