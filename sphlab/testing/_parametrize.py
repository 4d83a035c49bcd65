"""``parametrize_with_checks``: the contract suite as a pytest parametrisation."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from ..interfaces import Plugin
from ..registry import GROUPS, list_plugins, plugin_name
from .checks import Check, checks_for


def _instance(plugin: Plugin | type[Plugin]) -> Plugin:
    return plugin() if isinstance(plugin, type) else plugin


def plugin_check_pairs(plugins: Iterable[Plugin | type[Plugin]]
                       ) -> list[tuple[Plugin, Check, str]]:
    """(plugin instance, check, id) for every plugin and every check that applies to it;
    classes are instantiated with their defaults, once per pair."""
    out = []
    for p in plugins:
        for check in checks_for(p):
            inst = _instance(p)
            out.append((inst, check, f"{plugin_name(inst)}-{check.name}"))
    return out


def parametrize_with_checks(plugins: Iterable[Plugin | type[Plugin]],
                            expected_failures: Mapping[str, str | tuple[str, bool]] | None = None
                            ) -> Any:
    """A ``pytest.mark.parametrize("plugin, check", ...)`` over every applicable check of
    every plugin (classes or instances), with ids ``<plugin>-<check>``::

        @parametrize_with_checks(registered_plugins())
        def test_contract(plugin, check):
            check(plugin)

    ``expected_failures`` maps ids of known failures to a reason (or ``(reason, strict)``);
    those pairs are marked ``xfail`` (strict unless told otherwise).
    """
    import pytest

    expected = dict(expected_failures or {})
    params = []
    for plugin, check, pid in plugin_check_pairs(plugins):
        marks = []
        if pid in expected:
            reason = expected.pop(pid)
            reason, strict = reason if isinstance(reason, tuple) else (reason, True)
            marks.append(pytest.mark.xfail(reason=reason, strict=strict))
        params.append(pytest.param(plugin, check, id=pid, marks=marks))
    if expected:
        raise ValueError(f"expected_failures names no plugin check: {', '.join(expected)}")
    return pytest.mark.parametrize("plugin, check", params)


def registered_plugins(groups: Iterable[str] | None = None) -> list[type[Plugin]]:
    """Every registered plugin class of the given groups (all groups by default), through
    :func:`sphlab.registry.list_plugins`: a new plugin is tested once it is registered."""
    out: list[type[Plugin]] = []
    for g in groups or GROUPS:
        out.extend(list_plugins(g).values())
    return out
