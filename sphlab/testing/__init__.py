"""sphlab.testing: property-based operator tests and the public plugin contract suite.

- :mod:`sphlab.testing.strategies`: hypothesis strategies for particle clouds (lattices,
  jittered lattices, Poisson-disk samples, clouds next to walls with their ghosts),
  smoothing ratios and smooth test fields with exact derivatives;
- :mod:`sphlab.testing.checks`: the check functions per plugin kind, selected by the
  plugin's declared capabilities (:func:`checks_for`);
- :func:`parametrize_with_checks`: the suite as a pytest parametrisation;
- :mod:`sphlab.testing.profiles`: the hypothesis profiles (``ci``, ``thorough``);
- ``sphlab check GROUP NAME_OR_module:Class`` (:mod:`sphlab.testing.cli`).

Requires hypothesis (the ``test`` extra: ``pip install 'sphlab[test]'``).
"""

from . import strategies
from ._parametrize import parametrize_with_checks, plugin_check_pairs, registered_plugins
from .checks import Check, CheckResult, Item, checks_for, group_of, run_checks
from .profiles import PROFILES, load_profile, register_profiles

__all__ = [
    "strategies",
    "parametrize_with_checks",
    "plugin_check_pairs",
    "registered_plugins",
    "Check",
    "CheckResult",
    "Item",
    "checks_for",
    "group_of",
    "run_checks",
    "PROFILES",
    "load_profile",
    "register_profiles",
]
