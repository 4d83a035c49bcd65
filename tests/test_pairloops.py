"""The compiled pair loops (sphlab.pairloops, numba) give the numpy backend's results.

A pair's value is computed by the same operations in the same order, so kernel values
and per-pair geometry agree to the bit; the sums over a particle's pairs are added in
another order, so the operators and whole steps agree to round-off.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sphlab_plugins.kernels import CubicSpline
from test_performance_equivalence import _close, _run, _setup, _stepper

from sphlab import config, pairloops, registry
from sphlab import operators as op
from sphlab.neighbours import PairList
from sphlab.shifting import shift

numba = pytest.importorskip("numba")

KERNELS = ("cubic_spline", "quintic_spline", "wendland_c2", "wendland_c4")
SCENES = [
    ("no_slip", False, {}),
    ("no_slip", True, {"shifting": "fickian"}),
    ("free_slip", False, {"pressure_gradient": "symmetric", "shifting": "xu"}),
    ("periodic_x", False, {"pressure_gradient": "difference",
                           "divergence_weight": "mass"}),
    ("periodic", True, {"pressure_gradient": "harmonic", "geometry": "current",
                        "boundary": {"name": "mirror_ghosts", "tangential": "mirror"}}),
    ("no_slip", True, {"boundary": {"name": "hydrostatic_ghosts"}}),
    ("no_slip", True, {"boundary": {"name": "hydrostatic_ghosts"},
                       "pressure_gradient": "symmetric"}),
]


def _lists(kernel: str = "cubic_spline", sides: str = "no_slip", two_phase: bool = False):
    setup = _setup(900, sides=sides, two_phase=two_phase)
    h = 1.3 * setup.dx
    kern = registry.create("kernels", kernel)
    out = []
    for backend in ("numpy", "numba"):
        # the same search (the same pairs in the same order): geometry to the bit
        pl = PairList(setup.bounds, setup.sides, kern, h, skin=0.3 * h, backend=backend,
                      search="kdtree")
        pl.update(setup.x)
        out.append(pl)
    return setup, out


@pytest.mark.parametrize("kernel", KERNELS)
def test_compiled_geometry_equals_numpy_to_the_bit(kernel):
    _, (pn, pb) = _lists(kernel, sides="periodic")
    assert pb._kernel_code == pairloops.KERNEL_CODES[kernel]
    for k in PairList._GEOMETRY:
        assert np.array_equal(getattr(pn, k), getattr(pb, k)), k


def test_a_subclass_redefining_W_keeps_its_own_formula():
    class Bumped(CubicSpline):
        def W(self, r, h):
            return 2.0 * super().W(r, h)

    assert pairloops.kernel_code(Bumped()) == -1
    assert pairloops.kernel_code(CubicSpline()) == 0
    setup = _setup(400)
    h = 1.3 * setup.dx
    pl = PairList(setup.bounds, setup.sides, Bumped(), h, backend="numba")
    pl.update(setup.x)
    inside = pl.inside
    assert np.allclose(pl.W[inside], 2.0 * CubicSpline().W(pl.r[inside], h), rtol=1e-14)


@pytest.mark.parametrize("two_phase", [False, True])
@pytest.mark.parametrize("sides", ["no_slip", "periodic"])
def test_compiled_operators_equal_numpy(sides, two_phase):
    """Every operator the fused step calls, uniform and non-uniform branches."""
    setup, (pn, pb) = _lists(sides=sides, two_phase=two_phase)
    m, rho, mu = setup.m, setup.rho, setup.mu
    V = m / rho
    p = np.sin(3 * setup.x[:, 0]) * np.cos(2 * setup.x[:, 1])
    lap = registry.create("laplacians", "cleary_monaghan")
    c_ab = 2.0 / (pn.at_a(rho) + pn.at_b(rho))
    results = {}
    for pl in (pn, pb):
        v_xy = op.velocity_components(pl, setup.v)
        uni = [True, False] if not two_phase else [False]
        r = {}
        for u in uni:
            r[f"div{u}"] = op.divergence_pairs(pl, v_xy, V, uniform=u)
            r[f"grad{u}"] = op.gradient_pairs(pl, p, V, uniform=u)
            r[f"points{u}"] = op.gradient_of_points(pl, v_xy[0], V, uniform=u)
            r[f"visc{u}"] = op.morris_viscosity_pairs(pl, v_xy, m, rho, mu, 1e-4, uniform=u)
            r[f"density{u}"] = op.summation_density_pairs(pl, V, 1.7, uniform=u)
        r["harmonic"] = op.gradient_pairs(pl, p, V, pair_weight=c_ab)
        r["symmetric"] = op.gradient_symmetric_pairs(pl, p, m, rho)
        for sym in ([True, False] if not two_phase else [False]):
            K, w = op.assemble_ppe(pl, lap, m, rho, symmetric_pairs=sym)
            r[f"K{sym}"] = K.toarray()
            r[f"w{sym}"] = w
        results[pl.backend] = r
    assert results["numpy"].keys() == results["numba"].keys()
    for k, a in results["numpy"].items():
        assert _close(a, results["numba"][k], 1e-13), k
    assert pb._S_a is None and pb._S_b is None  # the compiled loops need no incidence sums


@pytest.mark.parametrize("sides, two_phase, extra", SCENES)
def test_compiled_steps_equal_numpy_steps(sides, two_phase, extra):
    """Five steps (direct solver) with walls, free slip, periodic images, two phases,
    the three pressure gradients, both divergence weights and both shiftings."""
    setup = _setup(sides=sides, two_phase=two_phase)
    out = {}
    for backend in ("numpy", "numba"):
        st = _stepper(setup, pair_backend=backend, warm_start=1, **extra)
        assert st.plist.backend == backend
        out[backend] = _run(st, 5)
    (sn, rn), (sb, rb) = out["numpy"], out["numba"]
    assert _close(sn.x, sb.x, 1e-13)
    assert _close(sn.v, sb.v, 1e-11)
    assert _close(sn.p, sb.p, 1e-10)
    for a, b in zip(rn, rb, strict=True):
        assert a.n_pairs == b.n_pairs
        for k in ("divergence_before", "divergence_after", "density_error"):
            assert getattr(a, k) == pytest.approx(getattr(b, k), rel=1e-9, abs=1e-13)


@pytest.mark.parametrize("two_phase", [False, True])
@pytest.mark.parametrize("sides", ["no_slip", "periodic"])
def test_shifting_on_compiled_geometry_equals_numpy(sides, two_phase):
    """The compiled Fickian concentration gradient (uniform and not) on both searches."""
    setup = _setup(sides=sides, two_phase=two_phase)
    out = []
    for backend in ("numpy", "numba"):
        st = _stepper(setup, pair_backend=backend, shifting="fickian")
        assert st.uniform is not two_phase
        _run(st, 1)
        out.append(shift(st, setup.x, setup.v, st.dt))
    assert _close(out[0][0], out[1][0], 1e-14)
    assert _close(out[0][1], out[1][1], 1e-13)


def test_backend_names_are_checked(monkeypatch):
    assert pairloops.resolve("auto") == "numba"
    with pytest.raises(ValueError, match="accepted: auto, numpy, numba"):
        pairloops.resolve("fortran")
    monkeypatch.setattr(pairloops, "numba", None)
    assert pairloops.resolve("auto") == "numpy"
    with pytest.raises(ValueError, match=r"numba is not installed .*accepted here: auto, numpy"):
        pairloops.resolve("numba")
    with pytest.raises(config.ConfigError, match="pair_backend"):
        config.resolve({"scene": {"name": "vortex_spindown"},
                      "numerics": {"pair_backend": "numba"}})


def test_cli_rejects_numba_when_it_is_missing(monkeypatch, tmp_path, capsys):
    """Exit 2, the key and the way out named, nothing written."""
    from sphlab.cli import main

    monkeypatch.setattr(pairloops, "numba", None)
    out = tmp_path / "run.nc"
    config = Path(__file__).resolve().parents[1] / "configs" / "vortex_spindown.yaml"
    rc = main(["run", str(config), "--quick", "--no-plots",
               "--set", "numerics.pair_backend=numba", "-o", str(out)])
    assert rc == 2 and not out.exists() and not list(tmp_path.iterdir())
    err = capsys.readouterr().err
    assert "numerics.pair_backend" in err and "sphlab[fast]" in err
