"""Hypothesis profiles of the contract suite.

``ci`` (the default): bounded examples, no deadline, ``print_blob=True`` so a failing
example is printed with the blob that reproduces it (``@reproduce_failure``).
``thorough``: many more examples, for long local runs. The profile is chosen by the
environment variable ``SPHLAB_HYPOTHESIS_PROFILE``; tests/conftest.py registers and
loads it for the test suite, ``sphlab check`` does the same for the command line.
"""

from __future__ import annotations

import os
from typing import Any

from hypothesis import HealthCheck, settings

ENV_VAR = "SPHLAB_HYPOTHESIS_PROFILE"
DEFAULT_PROFILE = "ci"

#: keyword arguments of ``hypothesis.settings.register_profile`` per profile
PROFILES: dict[str, dict[str, Any]] = {
    "ci": {"max_examples": 10, "deadline": None, "print_blob": True,
           "suppress_health_check": [HealthCheck.too_slow, HealthCheck.data_too_large]},
    "thorough": {"max_examples": 200, "deadline": None, "print_blob": True,
                 "suppress_health_check": [HealthCheck.too_slow, HealthCheck.data_too_large]},
}


def register_profiles() -> None:
    """Register every profile of :data:`PROFILES` with hypothesis."""
    for name, kw in PROFILES.items():
        settings.register_profile(name, **kw)


def load_profile(name: str | None = None) -> str:
    """Register the profiles and load ``name`` (default: ``$SPHLAB_HYPOTHESIS_PROFILE`` or
    ``ci``); returns the loaded name. An unknown name raises ValueError listing them."""
    register_profiles()
    name = name or os.environ.get(ENV_VAR) or DEFAULT_PROFILE
    if name not in PROFILES:
        raise ValueError(f"{ENV_VAR}={name!r}; accepted: {', '.join(PROFILES)}")
    settings.load_profile(name)
    return name
