"""The PPE systems a real run solves, captured from its solver (for the AMG tests)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def ppe_systems(config: str, sets: dict, steps: int) -> list[tuple]:
    """The PPE systems (K, f, x0, nullspace) that ``steps`` steps of the run of
    ``config`` (relative to the repository root, with the overrides ``sets``) solve."""
    from sphlab import config as C
    from sphlab.simulation import Simulation

    sim = Simulation(C.load(ROOT / config, {"time.t_end": 1.0, **sets}))
    systems = []
    orig = sim.solver.solve

    def spy(K, f, x0=None, nullspace=None, **kw):
        systems.append((K.copy(), f.copy(), None if x0 is None else x0.copy(),
                        None if nullspace is None else np.array(nullspace)))
        return orig(K, f, x0=x0, nullspace=nullspace, **kw)

    sim.solver.solve = spy
    for _ in range(steps):
        sim.stepper.step(sim.state)
    return systems
