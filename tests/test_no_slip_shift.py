"""The shift's velocity correction next to a no-slip wall (shifting.wall_images).

Defect (docs/free_surface.md, session 9): with the no-slip ghosts' velocity 2 v_wall - v
in the shift's Taylor correction (dr . grad) v, grad u at the first row holds the jump
from u to -u across the wall (d u / d y ~ u / y): a uniform stream along a no-slip floor
has its speed changed by the shift although its velocity field is constant, and in the
no-slip dam break at water's viscosity this fed 0.05 of the energy scale into the floor
row by T = 2.16, when the run was stopped. ``slip`` gives the images the free-slip mirror
in that correction only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sphlab import config as C
from sphlab.shifting import shift
from sphlab.simulation import Simulation

ROOT = Path(__file__).resolve().parents[1]


def _stream(bottom: str, wall_images: str) -> Simulation:
    """A uniform stream u = 1 m/s over the floor of a closed box (Poisson-disk start, so
    the Fickian shift is not zero), inviscid, no gravity."""
    return Simulation(C.resolve({
        "scene": {"name": "box", "size": [1.0, 1.0], "placement": "poisson_disk",
                  "sides": {"bottom": bottom, "top": "free_slip", "left": "periodic",
                            "right": "periodic"},
                  "velocity": {"profile": "uniform", "u": 1.0, "v": 0.0}},
        "particles": {"n": 400}, "time": {"dt": 0.002, "t_end": 0.002},
        "physics": {"viscosity": 0.0, "gravity": 0.0},
        "shifting": {"method": "fickian", "wall_images": wall_images},
        "checkpoint": {"every_steps": 0}}))


def _correction(sim: Simulation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(the shift's velocity change, its displacement, the positions) for the uniform
    stream, on the geometry of one step."""
    sim.stepper.step(sim.state)
    x = sim.state.x
    v = np.tile([1.0, 0.0], (len(x), 1))
    x_new, v_new = shift(sim.stepper, x, v, sim.stepper.dt)
    return v_new - v, x_new - x, x


@pytest.mark.parametrize("wall_images", ["ghosts", "slip"])
def test_the_shift_keeps_a_uniform_stream_uniform_at_a_no_slip_floor(wall_images):
    """With ``slip`` the correction of a constant velocity field is zero to the bit next
    to the no-slip floor as everywhere; with ``ghosts`` (the defect) the floor rows' speed
    changes: the jump to the ghosts' -u read as a velocity gradient."""
    dv, dr, x = _correction(_stream("no_slip", wall_images))
    dx = 1.0 / 20
    floor = x[:, 1] < 2.0 * dx
    assert np.abs(dr[floor]).max() > 1e-5  # the shift does move the floor rows
    if wall_images == "slip":
        assert np.abs(dv).max() == 0.0
    else:
        assert np.abs(dv[floor]).max() > 1e-3
        assert np.abs(dv[~floor]).max() == 0.0


def test_slip_images_change_nothing_on_free_slip_and_periodic_sides():
    a = _correction(_stream("free_slip", "ghosts"))
    b = _correction(_stream("free_slip", "slip"))
    for p, q in zip(a, b, strict=True):
        np.testing.assert_array_equal(p, q)


def test_bad_wall_images_value_is_refused_naming_the_key(tmp_path, capsys):
    from sphlab.cli import main

    rc = main(["run", str(ROOT / "configs" / "reference" / "dam_break.yaml"), "-o",
               str(tmp_path / "x.nc"), "--no-plots", "--no-progress",
               "--set", "shifting.wall_images=mirror"])
    assert rc == 2
    assert "shifting.wall_images" in capsys.readouterr().err
    assert not (tmp_path / "x.nc").exists()


@pytest.mark.slow
@pytest.mark.parametrize("wall_images, status", [("ghosts", "diverged"), ("slip", "ok")])
def test_no_slip_dam_break_at_water_viscosity_reaches_t3_with_slip_images(wall_images,
                                                                        status):
    """The shipped dam break with a no-slip floor and far wall at a/dx = 20 (800
    particles): with the ghosts' velocity in the shift's correction the mechanical-energy
    check stops it near T = 2.2; with ``slip`` it runs to T = 3.05 (about 10 s of CPU
    each)."""
    cfg = C.load(ROOT / "configs" / "reference" / "dam_break.yaml",
                 {"particles.n": 800, "scene.sides.bottom": "no_slip",
                  "scene.sides.right": "no_slip", "shifting.wall_images": wall_images})
    sim = Simulation(cfg)
    st = sim.run(progress=False)
    assert st.status == status, st.reason
    if status == "diverged":
        assert st.reason.startswith("mechanical energy gain")
    else:
        ds = sim.dataset()
        assert ds.attrs["metric_height_error_martin_moyce_max"] < 0.06
