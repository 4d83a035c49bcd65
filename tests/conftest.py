"""Shared test configuration.

Hypothesis profiles (defined in sphlab.testing.profiles, shared with ``sphlab check``):
``ci`` (the default: bounded examples, no deadline, print_blob=True) and ``thorough``
(long local runs), selected by the environment variable SPHLAB_HYPOTHESIS_PROFILE, e.g.
``SPHLAB_HYPOTHESIS_PROFILE=thorough python -m pytest tests/test_contract.py``.
Other fixtures may be appended below.
"""

from hypothesis import settings

from sphlab.testing.profiles import PROFILES, load_profile

for _name, _kw in PROFILES.items():
    settings.register_profile(_name, **_kw)
load_profile()  # $SPHLAB_HYPOTHESIS_PROFILE, default "ci"
