"""The project's own exceptions: every failure a user can cause is one of these, with a reason."""

from __future__ import annotations


class RlplanError(Exception):
    """Base class of every error rlplan raises on purpose."""


class ScenarioError(RlplanError, ValueError):
    """A scenario field is missing, unknown or invalid; ``field`` names it (dotted path)."""

    def __init__(self, field: str, reason: str):
        self.field = field
        self.reason = reason
        super().__init__(f"{field}: {reason}" if field else reason)

    def within(self, prefix: str) -> "ScenarioError":
        """The same error with ``prefix`` prepended to the field path."""
        if not prefix:
            return self
        joined = f"{prefix}.{self.field}" if self.field and not self.field.startswith("[") else f"{prefix}{self.field}"
        return ScenarioError(joined, self.reason)


class BuildError(RlplanError):
    """Generating, compiling or loading the C functions failed."""


class PlanError(RlplanError):
    """A plan could not be computed (not a singularity: those are results, see ``Plan.status``)."""


class ResultFileError(RlplanError):
    """A saved result is missing, truncated, tampered with or of an unknown format."""
