"""The dam break's front of the connected fluid body (front_position_body).

Defect (docs/free_surface.md, session 9): the front metric ``front_position`` is the
largest x of any particle, so on a no-slip floor it follows a single particle thrown
ahead of the surge (Z 2.63 against the body's 2.40 at T = 1.85, a/dx = 20).
``front_position_body`` is the front of the largest group of particles linked by
distances below 1.5 dx; ``front_particles_ahead`` counts the particles beyond it.
"""

from __future__ import annotations

import numpy as np
import pytest

from sphlab.free_surface_cases import BODY_LINK, body_front, dam_break_diagnostics

DX = 0.01
BOUNDS = (0.0, 0.4, 0.0, 0.3)


def _column(nx: int = 10, ny: int = 20, tip: int = 0) -> np.ndarray:
    """A lattice block nx x ny at spacing DX in the lower-left corner, with a
    one-particle-thick tip of ``tip`` particles along the floor ahead of it."""
    g = (np.arange(nx) + 0.5) * DX, (np.arange(ny) + 0.5) * DX
    x = np.column_stack([a.ravel() for a in np.meshgrid(*g, indexing="ij")])
    tail = np.column_stack([(nx + 0.5 + np.arange(tip)) * DX, np.full(tip, 0.5 * DX)])
    return np.vstack([x, tail])


def test_a_particle_thrown_ahead_is_not_the_body_front():
    x = _column()
    lone = np.array([[0.25, 0.005]])  # far ahead of the block, no neighbour
    d = dam_break_diagnostics(np.vstack([x, lone]), BOUNDS, DX)
    assert d["front_position"] == pytest.approx(0.25 + 0.5 * DX)  # the old metric reads it
    assert d["front_position_body"] == pytest.approx(10 * DX)  # the block's last column
    assert d["front_particles_ahead"] == 1


def test_a_small_clump_ahead_is_not_the_body_either():
    x = _column()
    clump = np.array([[0.25, 0.005], [0.26, 0.005], [0.255, 0.013]])
    front, ahead = body_front(np.vstack([x, clump]), DX)
    assert front == pytest.approx(9.5 * DX)
    assert ahead == 3


def test_a_thin_connected_tip_is_the_body_front():
    """A one-particle-thick tip along the floor (spacing dx, under the link) is part of
    the body: both metrics agree and nothing is ahead."""
    d = dam_break_diagnostics(_column(tip=6), BOUNDS, DX)
    assert d["front_position_body"] == d["front_position"] == pytest.approx(16 * DX)
    assert d["front_particles_ahead"] == 0


def test_the_link_length_separates_at_its_distance():
    x = _column()
    just_in = np.array([[(9.5 + 0.99 * BODY_LINK) * DX, 0.5 * DX]])
    just_out = np.array([[(9.5 + 1.01 * BODY_LINK) * DX, 0.5 * DX]])
    assert body_front(np.vstack([x, just_in]), DX) == (pytest.approx(just_in[0, 0]), 0)
    assert body_front(np.vstack([x, just_out]), DX) == (pytest.approx(9.5 * DX), 1)


def test_the_dam_break_dataset_holds_the_body_front_and_its_metrics(tmp_path):
    """A short dam break (800 particles, to T = 1.2): the series and the metrics are in
    the dataset beside the existing ones, with units and long names; on free-slip walls
    at this time the two fronts agree."""
    from pathlib import Path

    from sphlab import config as C
    from sphlab.simulation import Simulation

    root = Path(__file__).resolve().parents[1]
    cfg = C.load(root / "configs" / "reference" / "dam_break.yaml",
                 {"particles.n": 800, "time.t_end": 0.065, "time.output_every": 0.065})
    sim = Simulation(cfg)
    assert sim.run(progress=False).status == "ok"
    ds = sim.dataset()
    for name in ("front_position", "front_position_body", "front_particles_ahead"):
        assert name in ds and ds[name].attrs.get("long_name")
    np.testing.assert_array_equal(ds["front_position_body"].values,
                                  ds["front_position"].values)
    assert np.all(ds["front_particles_ahead"].values == 0)
    for key in ("front_error_martin_moyce_max", "front_body_error_martin_moyce_max",
                "front_body_error_koshizuka_oka_rms", "front_body_time_offset_martin_moyce",
                "front_particles_ahead_max"):
        assert f"metric_{key}" in ds.attrs
    assert ds.attrs["metric_front_body_error_martin_moyce_max"] == \
        ds.attrs["metric_front_error_martin_moyce_max"]
