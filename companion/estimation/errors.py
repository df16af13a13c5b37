"""The estimation package's errors."""

from __future__ import annotations

from companion.errors import CompanionError


class EstimationError(CompanionError, ValueError):
    """An estimator built or fed with values it cannot use (bad settings, a non-finite
    measurement)."""
