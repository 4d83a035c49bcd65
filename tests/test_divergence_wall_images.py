"""The wall images' velocity in the PPE's divergence (numerics.divergence_wall_images).

Defect (docs/free_surface.md, session 10): a no-slip ghost carries -u (the mirror of a
tangential velocity u across a resting wall), so the mirrored field is not
divergence-free: below the wall its divergence is -2 du/dx, and where the floor row
ends (the dam break's one-sided surge tip) the ghosts' -u does not cancel in the
difference divergence sum_j V_j (v_j - v_i) . grad W_ij even for a uniform stream. The
PPE then asks for a pressure that ejects the tip particles. ``slip`` gives the images
the free-slip mirror (normal component reversed, tangential kept) in that divergence
only; the viscous term keeps the ghosts.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sphlab import config as C
from sphlab import operators as op
from sphlab.simulation import Simulation

ROOT = Path(__file__).resolve().parents[1]
DAM = ROOT / "configs" / "reference" / "dam_break.yaml"


def _dam(wall_images: str, **extra) -> Simulation:
    """The dam break (800 particles) with a no-slip floor and far wall."""
    return Simulation(C.load(DAM, {"particles.n": 800, "scene.sides.bottom": "no_slip",
                                   "scene.sides.right": "no_slip",
                                   "numerics.divergence_wall_images": wall_images,
                                   **extra}))


def _stream_divergence(sim: Simulation, path: str) -> tuple[np.ndarray, np.ndarray, float]:
    """The PPE divergence of the uniform stream u = 1 m/s on the column's geometry, on the
    fused pair list or the reference path's directed pairs; (div, x, dx)."""
    st = sim.stepper
    x = sim.state.x
    v = np.tile([1.0, 0.0], (len(x), 1))
    if path == "fused":
        st.plist.update(x)
        div = op.divergence_pairs(st.plist, st._divergence_velocity(v), st.V,
                                  uniform=st.uniform)
    else:
        div = st.divergence(st.pairs(x), v)
    return div, x, sim.setup.dx


@pytest.mark.parametrize("path", ["fused", "reference"])
@pytest.mark.parametrize("wall_images", ["ghosts", "slip"])
def test_a_uniform_stream_along_a_no_slip_floor_is_divergence_free_with_slip(wall_images,
                                                                            path):
    """Floor-row particles away from the free-slip back wall: with ``slip`` the divergence
    of a uniform tangential stream is zero to the bit (the column's end too); with the
    ghosts (the defect) it is zero to round-off along the row, where the ghosts' -u
    cancel by symmetry, but not at the row's end, the column's front (0.2 u/dx there)."""
    div, x, dx = _stream_divergence(_dam(wall_images), path)
    floor = (x[:, 1] < dx) & (x[:, 0] > 3.0 * dx)  # the back wall's images left out
    front = x[:, 0] > x[:, 0].max() - 2.0 * dx
    if wall_images == "slip":
        assert np.abs(div[floor]).max() == 0.0
    else:
        assert np.abs(div[floor & ~front]).max() < 1e-9 / dx
        assert np.abs(div[floor & front]).max() > 0.1 / dx


def test_the_viscous_term_keeps_the_no_slip_ghosts():
    """``slip`` changes the divergence only: the viscous acceleration of the stream at the
    floor row is the same (and not zero: the no-slip wall drags it)."""
    a = {}
    for wall_images in ("ghosts", "slip"):
        sim = _dam(wall_images)
        st = sim.stepper
        x = sim.state.x
        v = np.tile([1.0, 0.0], (len(x), 1))
        a[wall_images] = st.viscous_acceleration(st.pairs(x), v)
    np.testing.assert_array_equal(a["ghosts"], a["slip"])
    assert np.abs(a["slip"][:, 0]).max() > 0.0


def _steps(cfg, n: int) -> tuple[np.ndarray, ...]:
    """x, v, p after n steps; numpy's global random state seeded first (pyamg draws the
    start vectors of its spectral-radius estimates from it, so two runs in one process
    differ in the last bits otherwise)."""
    np.random.seed(14)
    sim = Simulation(cfg)
    for _ in range(n):
        sim.stepper.step(sim.state)
    return sim.state.x.copy(), sim.state.v.copy(), np.asarray(sim.state.p).copy()


SHIPPED = sorted((ROOT / "configs").glob("*.yaml")) + sorted(
    (ROOT / "configs" / "reference").glob("*.yaml"))


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_every_shipped_config_keeps_the_ghosts_by_default(path):
    cfg = C.load(path)
    assert cfg.numerics.divergence_wall_images == "ghosts"
    from sphlab.simulation import numerics_from

    assert numerics_from(cfg).divergence_wall_images == "ghosts"


@pytest.mark.parametrize("name, n", [("dam_break", 800), ("dam_break_lobovsky", 800),
                                     ("elliptic_drop", 314), ("taylor_green", 400)])
def test_slip_changes_nothing_on_free_slip_periodic_and_open_sides(name, n):
    """The shipped cases whose sides are all free-slip, periodic or open: ``slip`` gives
    the ghosts' own velocity map, the same bits over four steps (fused path)."""
    path = ROOT / "configs" / "reference" / f"{name}.yaml"
    base = {"particles.n": n}
    a = _steps(C.load(path, base), 4)
    b = _steps(C.load(path, base | {"numerics.divergence_wall_images": "slip"}), 4)
    for p, q in zip(a, b, strict=True):
        np.testing.assert_array_equal(p, q)


def test_slip_changes_the_no_slip_step():
    """On the no-slip floor the option does act (the first steps' pressures differ)."""
    a = _steps(_dam("ghosts").cfg, 3)
    b = _steps(_dam("slip").cfg, 3)
    assert not np.array_equal(a[2], b[2])


def test_bad_value_is_refused_naming_the_key(tmp_path, capsys):
    from sphlab.cli import main

    rc = main(["run", str(DAM), "-o", str(tmp_path / "x.nc"), "--no-plots", "--no-progress",
               "--set", "numerics.divergence_wall_images=mirror"])
    assert rc == 2
    assert "numerics.divergence_wall_images" in capsys.readouterr().err
    assert not (tmp_path / "x.nc").exists()


def test_slip_is_refused_with_wall_particles():
    cfg = C.load(ROOT / "configs" / "reference" / "towed_cylinder.yaml",
                 {"particles.n": 400, "numerics.divergence_wall_images": "slip"})
    with pytest.raises(ValueError, match="divergence_wall_images"):
        Simulation(cfg)
