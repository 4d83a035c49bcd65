"""``sphlab check GROUP NAME_OR_module:Class``: the contract suite on one plugin.

Prints one verdict line per applicable check (PASS/FAIL, the measured numbers and their
bounds, the worst or falsifying case) and a summary. Exit codes: 0 every check passed,
1 some failed, 2 bad input (unknown group or plugin, a class that is not a plugin of
that group, a plugin that cannot be built with its default parameters, hypothesis not
installed).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


def _bad(msg: str) -> int:
    print(f"sphlab check: error: {msg}", file=sys.stderr)
    return EXIT_BAD_INPUT


def main(args: argparse.Namespace) -> int:
    """Run the suite on ``args.plugin`` of ``args.group``; returns the exit code."""
    from ..registry import GROUPS, SECTION_GROUP, PluginError, get_plugin_class

    group = SECTION_GROUP.get(args.group, args.group)  # "kernel" is accepted for "kernels"
    if group not in GROUPS:
        return _bad(f"unknown plugin group {args.group!r}; groups: {', '.join(GROUPS)}")
    if ":" in args.plugin and "" not in sys.path and os.getcwd() not in sys.path:
        sys.path.insert(0, os.getcwd())  # module:Class from the working directory too
    try:
        cls = get_plugin_class(group, args.plugin)
    except PluginError as exc:
        return _bad(str(exc))
    try:
        from . import checks as C
        from .profiles import load_profile
    except ImportError as exc:
        return _bad(f"the contract suite needs hypothesis ({exc}); install the test extra: "
                    "pip install 'sphlab[test]'")
    try:
        profile = load_profile()
    except ValueError as exc:
        return _bad(str(exc))
    try:
        plugin = cls()
    except Exception as exc:
        return _bad(f"{args.plugin!r} cannot be built with its default parameters: "
                    f"{type(exc).__name__}: {exc}")
    from hypothesis import settings

    # no example database in the user's working directory
    settings.register_profile("_sphlab_check", settings(settings.default, database=None))
    settings.load_profile("_sphlab_check")

    checks = C.checks_for(plugin)
    print(f"sphlab check {group} {args.plugin} ({cls.__module__}:{cls.__qualname__}): "
          f"{len(checks)} checks, hypothesis profile {profile!r}")
    n_fail = 0
    t_all = time.perf_counter()
    for check in checks:
        t0 = time.perf_counter()
        res = check.run(plugin)
        n_fail += not res.passed
        print(f"{res.line()}  ({res.n_cases} case{'s' if res.n_cases != 1 else ''}, "
              f"{time.perf_counter() - t0:.1f} s)", flush=True)
    n = len(checks)
    print(f"{n - n_fail} passed, {n_fail} failed ({time.perf_counter() - t_all:.1f} s)")
    return EXIT_OK if n_fail == 0 else EXIT_FAILED
