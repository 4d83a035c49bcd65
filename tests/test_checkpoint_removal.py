"""Checkpoints of free-surface runs and of runs that have removed particles (issue 14).

A slab of 400 particles thrown up through an open top loses particles at steps 8 and 12;
checkpoints every 5 steps (the one at step 10 after the first removal, before the
second); the resumed runs give the uninterrupted run's dataset to the bit (every
variable, the free-surface series, probes and snapshots' flags included). Before format
version 2 such a run wrote no checkpoint after its first removal, and a free-surface run
resumed before any removal lost its free-surface and probe records (the dataset could
not be assembled).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_reliability import _max_difference as _reliability_difference

from sphlab import config as C
from sphlab.checkpoint import CheckpointError, checkpoint_path, load, previous_path
from sphlab.simulation import Simulation

ROOT = Path(__file__).resolve().parents[1]


def _max_difference(a, b) -> float:
    """Largest absolute difference over every non-timing variable, and equal metrics."""
    return _reliability_difference(a, b, metrics=True)


def _slab(every: int = 5) -> C.RunConfig:
    """Water thrown up at 2 m/s under gravity through an open top: particles leave at
    steps 8 and 12 (AMG-CG warm-started, Fickian shifting, divergence detection, two
    probes, a no-slip side)."""
    return C.resolve({
        "scene": {"name": "box", "size": [1.0, 1.0],
                  "sides": {"top": "open", "bottom": "free_slip", "left": "free_slip",
                            "right": "no_slip"},
                  "fill": [{"shape": "rectangle", "bounds": [0.0, 1.0, 0.0, 0.9]}],
                  "velocity": {"profile": "uniform", "u": 0.0, "v": 2.0},
                  "density": 1000.0},
        "particles": {"n": 400}, "time": {"dt": 0.01, "t_end": 0.2, "output_every": 0.05},
        "physics": {"viscosity": 1e-3, "gravity": 9.81},
        "solver": {"name": "pyamg_cg", "rtol": 1e-8}, "shifting": {"method": "fickian"},
        "boundary": {"name": "hydrostatic_ghosts"},
        "free_surface": {"detection": "divergence"},
        "checkpoint": {"every_steps": every},
        "probes": [{"position": [0.5, 0.3]},
                   {"position": [0.5, 0.95], "quantities": ["pressure"]}]})


@pytest.fixture(scope="module")
def slab_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("slab") / "slab.nc"
    sim = Simulation(_slab())
    assert sim.run(progress=False, output=out).status == "ok"
    ckpt = checkpoint_path(out)
    return sim, sim.dataset(), {15: ckpt, 10: previous_path(ckpt)}


def test_the_slab_removes_particles_before_and_after_the_checkpoints(slab_run):
    sim, ref, ckpts = slab_run
    removed = ref["n_removed"].values
    first, last = np.flatnonzero(removed)[0], np.flatnonzero(np.diff(removed))[-1] + 1
    assert 0 < first < 10 < last  # a removal before the checkpoint at 10 and after it
    assert removed[-1] == ref.sizes["particle"] - sim.setup.n > 0
    for step, path in ckpts.items():
        assert load(path)["meta"]["step"] == step


@pytest.mark.parametrize("step", [10, 15])
def test_resume_after_removals_is_bit_identical(slab_run, step):
    """A fresh simulation restored from a checkpoint written after particles were removed
    removes the same particles (the stored ids), gets the stepper's state back and runs
    to the end: the uninterrupted run's dataset to the bit."""
    sim, ref, ckpts = slab_run
    b = Simulation(_slab())
    b.restore(ckpts[step])
    assert b.state.step == step
    n_removed = int(ref["n_removed"].values[step])
    assert n_removed > 0 and b.setup.n == ref.sizes["particle"] - n_removed
    assert len(b.ids) == b.setup.n == len(b.stepper.m) == len(b.state.x)
    assert b.run(progress=False).status == "ok"
    np.testing.assert_array_equal(b.ids, sim.ids)
    ds = b.dataset()
    assert ds.sizes == ref.sizes
    assert _max_difference(ds, ref) == 0.0
    assert list(ds.attrs["resumed_at_steps"]) == [step]


def test_free_surface_run_resumes_with_its_records(tmp_path):
    """The shipped dam break (divergence detection, a probe) at 800 particles: checkpoints
    every 10 steps, resumed from the one before the last (no particle has left yet): the
    free-surface series, the probe and the snapshots' flags continue (before version 2
    they were lost and the dataset could not be assembled)."""
    from helpers_scenes import run_and_resume

    cfg = C.load(ROOT / "configs" / "reference" / "dam_break.yaml",
                 {"particles.n": 800, "time.t_end": 0.012, "time.output_every": 0.005,
                  "checkpoint.every_steps": 10})
    a, b = run_and_resume(cfg, tmp_path / "db.nc")
    ds = b.dataset()
    assert len(ds["n_free_surface"]) == len(ds["time"]) and ds["n_free_surface"][-1] > 0
    assert "probe_pressure" in ds and "free_surface" in ds
    assert _max_difference(a.dataset(), ds) == 0.0


def _as_version_1(src: Path, dst: Path) -> None:
    """Rewrite a checkpoint as format version 1 wrote it (no ids, free-surface or probe
    records, snapshot keys, initial count)."""
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(bytes(arrays.pop("meta")).decode())
    meta["version"] = 1
    for k in ("n_initial", "snapshot_vars", "fs_records", "n_probes"):
        meta.pop(k)
    for k in list(arrays):
        if k == "ids" or k.startswith(("fs", "probe_", "snap_free_surface", "state_surface")):
            del arrays[k]
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez(dst, **arrays)


def test_version_1_checkpoints_resume_without_free_surface_and_are_refused_with(tmp_path):
    """Backward compatibility: a version 1 checkpoint of a run without detection, open
    sides or probes resumes to the bit; one of a free-surface run is refused, saying
    why (it lacks the records)."""
    cfg = C.load(ROOT / "configs" / "vortex_spindown.yaml",
                 {"particles.n": 100, "scene.placement": "lattice", "time.dt": 0.002,
                  "time.t_end": 0.02, "time.output_every": 0.01,
                  "checkpoint.every_steps": 4}, quick=True)
    out = tmp_path / "v.nc"
    a = Simulation(cfg)
    assert a.run(progress=False, output=out).status == "ok"
    old = tmp_path / "v1.ckpt.npz"
    _as_version_1(checkpoint_path(out), old)
    b = Simulation(cfg)
    b.restore(old)
    b.run(progress=False)
    assert _max_difference(a.dataset(), b.dataset()) == 0.0

    cfg = _slab(every=3)
    out = tmp_path / "s.nc"
    cfg_short = C.resolve(cfg.model_dump(mode="json"), {"time.t_end": 0.05})
    assert Simulation(cfg_short).run(progress=False, output=out).status == "ok"
    _as_version_1(checkpoint_path(out), old)
    with pytest.raises(CheckpointError, match="format version 1.*free-surface records"):
        Simulation(cfg_short).restore(old)
