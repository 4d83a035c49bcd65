"""Checkpoints: everything a run needs to continue bit for bit, written atomically.

A checkpoint is one ``.npz`` file (NumPy arrays, no pickles) beside the run dataset:
``OUT.nc`` -> ``OUT.ckpt.npz``, the one before it kept as ``OUT.ckpt.prev.npz``. It holds

- the :class:`~sphlab.stepper.State` (x, v, p, t, step) and the stepper's dt;
- the records so far: time series, scene diagnostics, snapshots (with their times and
  flags), the run counters (unconverged solves, next output time, wall time);
- the solver's warm start: the pressure p (the next solve's x0) and the matrix the
  solver was last set up with (its preconditioner / AMG hierarchy). pyamg hierarchies do
  not pickle, so a resumed run sets a *fresh* solver up with that same matrix (the build
  is deterministic) and copies back the solver's plain attributes (counters, flags,
  shapes): the resumed steps are preconditioned exactly as the uninterrupted run's;
- the plain attributes (numbers, strings, arrays, NumPy generators) of the scene, so
  stateful diagnostics continue; the RNG state of the simulation when it has one;
- free surfaces and open sides (format version 2): the original index of each particle
  still in the domain (``ids``: a run that has removed particles through an open side
  is resumed by removing the same particles from the freshly built set-up, state and
  stepper constants before the stepper's own state is put back), the series of removed /
  surface / active particles, the probe records and the snapshots' ``free_surface``
  flags. Version 1 files (no such records; never written after a removal) are read for
  runs without free-surface detection, open sides or probes and refused, with the reason,
  for the others;
- the resolved configuration: a resume with a different configuration is refused,
  naming the differing keys (``checkpoint.*`` may differ: it changes no result);
- a fingerprint of the initial particle set-up (the set-up at t = 0, before any removal),
  so a scene that builds differently (another library version) is refused too.

A stepper, solver or scene can take over its own part by defining
``checkpoint_state() -> dict`` (values: JSON scalars, lists, NumPy arrays) and
``restore_checkpoint_state(state)``.

Writing: to a temporary file in the same directory, flushed and fsync'ed, then the
current checkpoint is renamed to ``.prev`` and the new one renamed into place, so at any
moment at least one complete checkpoint exists. Reading checks the zip CRCs; a truncated
or corrupt checkpoint raises :class:`CheckpointError` and :func:`load_latest` falls back to
the previous one.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from . import registry
from .output import FILE_MODE
from .schema import SNAPSHOT_VARS

FORMAT = "sphlab-checkpoint"
VERSION = 2
#: versions this module reads (1: before the free-surface records, see :func:`restore`)
READABLE = (1, 2)
#: configuration keys that may differ between a checkpoint and its resume
FREE_KEYS = ("checkpoint.",)


class CheckpointError(RuntimeError):
    """A checkpoint is missing, unreadable or belongs to another configuration."""


# --------------------------------------------------------------------------- paths
def checkpoint_path(output: str | Path) -> Path:
    """The checkpoint of a run dataset: ``OUT.nc`` -> ``OUT.ckpt.npz``."""
    output = Path(output)
    stem = output.name[:-3] if output.name.endswith(".nc") else output.name
    return output.with_name(f"{stem}.ckpt.npz")


def previous_path(path: str | Path) -> Path:
    """The previous checkpoint kept beside ``path``: ``X.ckpt.npz`` -> ``X.ckpt.prev.npz``."""
    path = Path(path)
    stem = path.name[:-4] if path.name.endswith(".npz") else path.name
    return path.with_name(f"{stem}.prev.npz")


def remove(path: str | Path) -> None:
    """Delete a checkpoint and its previous one (missing files are fine)."""
    for p in (Path(path), previous_path(path)):
        try:
            p.unlink()
        except FileNotFoundError:
            pass


# --------------------------------------------------------------------------- plain state
def _encode(value: Any) -> tuple[str, Any] | None:
    """("json", v) or ("array", a) for a value that can be stored; None to skip it."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return "json", value
    if isinstance(value, np.ndarray):
        return ("array", value) if value.dtype.kind in "biuf" else None
    if isinstance(value, np.generic) and value.dtype.kind in "biuf":
        return "json", {"__np__": value.dtype.str, "v": value.item()}
    if isinstance(value, np.random.Generator):
        return "json", {"__rng__": value.bit_generator.state}
    if isinstance(value, (tuple, list)):
        items = [_encode(v) for v in value]
        if all(it is not None and it[0] == "json" for it in items):
            return "json", {"__seq__": "tuple" if isinstance(value, tuple) else "list",
                            "v": [it[1] for it in items]}  # type: ignore[index]
    return None


def _decode(value: Any) -> Any:
    if isinstance(value, dict):
        if "__np__" in value:
            return np.dtype(value["__np__"]).type(value["v"])
        if "__rng__" in value:
            st = value["__rng__"]
            g = np.random.Generator(getattr(np.random, st["bit_generator"])())
            g.bit_generator.state = st
            return g
        if "__seq__" in value:
            items = [_decode(v) for v in value["v"]]
            return tuple(items) if value["__seq__"] == "tuple" else items
    return value


class _Packer:
    """Splits object states into JSON and arrays. Arrays that *are* the state's x, v or p
    (identity, as a warm-start history may hold them) are stored as aliases and restored
    as the restored state's arrays, so identity checks in the owner's code still hold."""

    def __init__(self, arrays: dict[str, np.ndarray], state: Any) -> None:
        self.arrays = arrays
        self.alias = {id(getattr(state, k)): f"state.{k}" for k in ("x", "v", "p")}

    def array(self, a: np.ndarray, prefix: str) -> dict:
        if id(a) in self.alias:
            return {"__alias__": self.alias[id(a)]}
        name = f"{prefix}_{len(self.arrays)}"
        self.arrays[name] = a
        return {"__array__": name}

    def pack(self, prefix: str, state: dict[str, Any]) -> dict:
        js: dict[str, Any] = {}
        for k, v in state.items():
            if isinstance(v, np.ndarray):
                if v.dtype.kind in "biuf":
                    js[k] = self.array(v, prefix)
            elif (isinstance(v, (list, tuple)) and v
                  and all(isinstance(a, np.ndarray) and a.dtype.kind in "biuf" for a in v)):
                js[k] = {"__arrays__": [self.array(a, prefix) for a in v],
                         "seq": "tuple" if isinstance(v, tuple) else "list"}
            elif _replayable(v):
                js[k] = {"__replay__": self.array(v.x_build, prefix),
                         "attrs": self.pack(prefix, _scalars(v))}
            else:
                enc = _encode(v)
                if enc is not None:
                    js[k] = enc[1]
        return js


def _replayable(v: Any) -> bool:
    """An object rebuilt from positions (the stepper's Verlet pair list): ``rebuild(x)``
    with ``x_build`` the positions of its last build."""
    return (isinstance(getattr(v, "x_build", None), np.ndarray)
            and callable(getattr(v, "rebuild", None)))


def _scalars(obj: Any) -> dict[str, Any]:
    return {k: v for k, v in vars(obj).items()
            if v is None or isinstance(v, (bool, int, float, str, np.generic))}


def _unpack(js: dict[str, Any], arrays: dict[str, np.ndarray], state: Any,
            target: Any = None) -> dict[str, Any]:
    """Inverse of :meth:`_Packer.pack`; replayable sub-objects are rebuilt in ``target``."""

    def arr(ref: dict) -> np.ndarray:
        if "__alias__" in ref:
            return getattr(state, ref["__alias__"].split(".", 1)[1])
        return arrays[ref["__array__"]].copy()

    out: dict[str, Any] = {}
    for k, v in js.items():
        if isinstance(v, dict) and ("__array__" in v or "__alias__" in v):
            out[k] = arr(v)
        elif isinstance(v, dict) and "__arrays__" in v:
            items = [arr(r) for r in v["__arrays__"]]
            out[k] = tuple(items) if v["seq"] == "tuple" else items
        elif isinstance(v, dict) and "__replay__" in v:
            sub = getattr(target, k, None)
            if not callable(getattr(sub, "rebuild", None)):
                raise CheckpointError(f"cannot rebuild {k!r}: the object has no rebuild()")
            sub.rebuild(arr(v["__replay__"]))
            for a, val in _unpack(v["attrs"], arrays, state).items():
                setattr(sub, a, val)
        else:
            out[k] = _decode(v)
    return out


#: stepper attributes a checkpoint leaves alone: built from the configuration, or the
#: geometry of the last step only (rebuilt by the next step)
_STEPPER_SKIP = ("setup", "kernel", "laplacian", "solver", "num", "boundary", "_last_pairs",
                 "_last_from_plist", "m", "rho", "mu", "V", "ones", "gravity")


def _object_state(obj: Any, skip: tuple[str, ...] = ()) -> dict[str, Any]:
    if callable(getattr(obj, "checkpoint_state", None)):
        return dict(obj.checkpoint_state())
    return {k: v for k, v in vars(obj).items() if k not in skip}


def _restore_object(obj: Any, state: dict[str, Any]) -> None:
    if callable(getattr(obj, "restore_checkpoint_state", None)):
        obj.restore_checkpoint_state(state)
        return
    for k, v in state.items():
        setattr(obj, k, v)


def _pack_legacy_rng(name: str, state: tuple, arrays: dict[str, np.ndarray]) -> dict:
    """``np.random.get_state()`` (MT19937 keys array + position + Gaussian cache)."""
    kind, keys, pos, has_gauss, cached = state
    arrays[name] = np.asarray(keys, dtype=np.uint32)
    return {"kind": kind, "keys": name, "pos": int(pos), "has_gauss": int(has_gauss),
            "cached": float(cached)}


def _unpack_legacy_rng(js: dict, arrays: dict[str, np.ndarray]) -> tuple:
    return (js["kind"], arrays[js["keys"]].copy(), js["pos"], js["has_gauss"], js["cached"])


# --------------------------------------------------------------------------- helpers
def setup_fingerprint(setup: Any) -> str:
    """sha256 of the initial particle set-up (positions, velocities, properties)."""
    h = hashlib.sha256()
    for name in ("x", "v", "m", "rho", "mu", "phase"):
        a = np.ascontiguousarray(getattr(setup, name))
        h.update(name.encode())
        h.update(str(a.dtype).encode() + str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def initial_fingerprint(sim: Any) -> str:
    """The fingerprint of the simulation's set-up at t = 0: the one it remembered before
    its first particle removal (``Simulation.initial_fingerprint``), else its set-up's."""
    own = getattr(sim, "initial_fingerprint", None)
    return own() if callable(own) else setup_fingerprint(sim.setup)


def n_initial(sim: Any) -> int:
    """Particles at t = 0 (the dataset's particle dimension; removals do not change it)."""
    setup0 = getattr(sim, "setup0", None)
    return len(setup0["m"]) if setup0 else int(sim.setup.n)


def _snapshot_keys(sim: Any) -> list[str]:
    """The per-particle snapshot variables: :data:`SNAPSHOT_VARS`, then the others the
    snapshots hold (``free_surface`` with detection on), in the snapshots' order."""
    keys = list(SNAPSHOT_VARS)
    if sim.snapshots:
        keys += [k for k in sim.snapshots[0] if k not in keys]
    elif getattr(getattr(sim, "free_surface", None), "active", False):
        keys.append("free_surface")
    return keys


def _flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(d, dict):
        return {prefix[:-1]: d}
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def config_differences(saved: dict, current: dict) -> list[str]:
    """Dotted keys whose values differ (``checkpoint.*`` excluded), as ``key: a -> b``."""
    a, b = _flatten(saved), _flatten(current)
    diffs = []
    for k in sorted(set(a) | set(b)):
        if k.startswith(FREE_KEYS):
            continue
        if a.get(k, "(unset)") != b.get(k, "(unset)"):
            diffs.append(f"{k}: {a.get(k, '(unset)')!r} in the checkpoint, "
                         f"{b.get(k, '(unset)')!r} now")
    return diffs


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _atomic_savez(path: Path, arrays: dict[str, np.ndarray]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, FILE_MODE)
        if path.exists():
            os.replace(path, previous_path(path))  # keep the last good one
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


# --------------------------------------------------------------------------- save / load
def save(sim: Any, path: str | Path) -> Path:
    """Write the checkpoint of a :class:`~sphlab.simulation.Simulation`."""
    import scipy.sparse as sp

    path = Path(path)
    arrays: dict[str, np.ndarray] = {}
    s = sim.state
    arrays["state_x"] = np.asarray(s.x, dtype=float)
    arrays["state_v"] = np.asarray(s.v, dtype=float)
    arrays["state_p"] = np.asarray(s.p, dtype=float)
    arrays["state_t"] = np.asarray(float(s.t))
    rec_keys = list(sim.records)
    for i, k in enumerate(rec_keys):
        arrays[f"rec{i}"] = np.asarray(sim.records[k], dtype=float)
    diag_keys = list(sim.diag_records)
    for i, k in enumerate(diag_keys):
        arrays[f"diag{i}"] = np.asarray(sim.diag_records[k], dtype=float)
    n0 = n_initial(sim)  # snapshots keep the particle dimension of t = 0
    snap_keys = _snapshot_keys(sim)
    for k in snap_keys:
        arrays[f"snap_{k}"] = (np.stack([snap[k] for snap in sim.snapshots])
                               if sim.snapshots else np.zeros((0, n0)))
    fs_keys = list(getattr(sim, "fs_records", {}))
    for i, k in enumerate(fs_keys):
        arrays[f"fs{i}"] = np.asarray(sim.fs_records[k], dtype=np.int64)
    probes = getattr(sim, "probes", None)
    n_probes = len(probes) if probes is not None else 0
    for k in ("p", "u", "v") if n_probes else ():
        rec = probes.records[k]
        arrays[f"probe_{k}"] = (np.stack(rec) if rec else np.zeros((0, n_probes)))
    arrays["ids"] = np.asarray(getattr(sim, "ids", np.arange(sim.setup.n)), dtype=np.int64)
    surface = getattr(s, "surface", None)
    if isinstance(surface, np.ndarray):
        arrays["state_surface"] = surface
    arrays["snap_times"] = np.asarray(sim.snap_times, dtype=float)
    arrays["snap_flags"] = np.asarray(sim.snap_flags, dtype=np.int8)
    A = sim.solver_setup_matrix()
    solver_matrix = None
    if A is not None:
        A = sp.csr_matrix(A)
        arrays["solverA_data"], arrays["solverA_indices"] = A.data, A.indices
        arrays["solverA_indptr"] = A.indptr
        solver_matrix = list(A.shape)
    packer = _Packer(arrays, s)
    rng_now = _pack_legacy_rng("rng_now", sim.global_rng_state(), arrays)
    rng_setup = (None if sim._solver_setup_rng is None else
                 _pack_legacy_rng("rng_setup", sim._solver_setup_rng, arrays))
    meta = {
        "format": FORMAT, "version": VERSION,
        "global_rng": rng_now, "solver_setup_rng": rng_setup,
        "config": sim.cfg.model_dump(mode="json"),
        "setup_fingerprint": initial_fingerprint(sim),
        "n_initial": int(n0), "snapshot_vars": snap_keys, "fs_records": fs_keys,
        "n_probes": int(n_probes),
        "step": int(s.step), "t": float(s.t),
        "records": rec_keys, "diagnostics": diag_keys,
        "unconverged": int(sim._unconverged), "next_snap": int(sim._next_snap),
        "last_dt": float(sim._last_dt), "wall_seconds": float(sim.wall_seconds),
        "resumed_at": [int(k) for k in sim.resumed_at],
        "stepper_dt": float(sim.stepper.dt),
        "stepper": packer.pack("stepper", _object_state(sim.stepper, _STEPPER_SKIP)),
        "solver_matrix": solver_matrix,
        "solver": packer.pack("solver", _object_state(sim.solver, ("setup",))),
        "scene": packer.pack("scene", _object_state(sim.scene)),
        "rng": None if sim.rng is None else _encode(sim.rng)[1],  # type: ignore[index]
    }
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    _atomic_savez(path, arrays)
    return path


def load(path: str | Path) -> dict[str, Any]:
    """Read and check one checkpoint file: ``{"meta": ..., "arrays": ...}``."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(bytes(arrays.pop("meta")).decode())
    except Exception as exc:
        raise CheckpointError(f"checkpoint {path} is unreadable (truncated or corrupt): "
                              f"{type(exc).__name__}: {exc}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not an sphlab checkpoint")
    if meta.get("version") not in READABLE:
        raise CheckpointError(f"checkpoint {path} has format version {meta.get('version')}, "
                              f"this sphlab reads versions "
                              f"{', '.join(map(str, READABLE))}")
    return {"meta": meta, "arrays": arrays, "path": path}


def load_latest(path: str | Path) -> tuple[dict[str, Any], Path]:
    """The checkpoint at ``path``, or the previous one when it is unreadable; the data's
    ``problems`` list says why the newer one was skipped."""
    path = Path(path)
    problems = []
    for p in (path, previous_path(path)):
        try:
            data = load(p)
        except CheckpointError as exc:
            problems.append(str(exc))
            continue
        data["problems"] = problems
        return data, p
    raise CheckpointError("; ".join(problems))


def _remove_as_checkpointed(sim: Any, ids: np.ndarray, n0: int) -> None:
    """Remove from the freshly built simulation the particles the checkpointed run had
    removed (all but ``ids``, the original indices of those still in the domain), as
    :meth:`Simulation.remove_outflow` did: the set-up, the state and the stepper's
    per-particle constants shrink together, before the stepper's own state (its pair list
    rebuilt at the checkpointed positions, the warm-start history) is put back."""
    from .free_surface import remove_particles

    ids = np.asarray(ids, dtype=np.int64)
    if ids.ndim != 1 or len(ids) > n0 or (len(ids) and (ids[0] < 0 or ids[-1] >= n0)) \
            or np.any(np.diff(ids) <= 0):
        raise ValueError(f"particle ids are not an increasing subset of range({n0})")
    keep = np.zeros(n0, dtype=bool)
    keep[ids] = True
    remove_particles(sim.stepper, sim.state, sim.setup, keep)
    sim.ids = ids.copy()


def restore(sim: Any, data: dict[str, Any]) -> None:
    """Put a freshly built simulation into the checkpointed state."""
    import scipy.sparse as sp

    meta, arrays = data["meta"], data["arrays"]
    where = data.get("path", "the checkpoint")
    diffs = config_differences(meta["config"], sim.cfg.model_dump(mode="json"))
    if diffs:
        raise CheckpointError(f"{where} was written with another configuration; refusing "
                              "to resume. Differing keys:\n  " + "\n  ".join(diffs))
    if meta["setup_fingerprint"] != initial_fingerprint(sim):
        raise CheckpointError(f"{where}: the scene now builds a different initial particle "
                              "set-up than the checkpointed run (another library version?); "
                              "refusing to resume")
    version = int(meta.get("version", 1))
    probes = getattr(sim, "probes", None)
    if version < 2 and (getattr(sim, "fs_records", None) or (probes is not None
                                                             and len(probes))):
        raise CheckpointError(
            f"{where} has format version {version}, which does not hold the free-surface "
            "records (removed / surface particles, the snapshots' free_surface flags) nor "
            "the probe records this run has; it cannot be resumed from it: run it again "
            "from the start (this sphlab writes version 2)")
    try:
        s = sim.state
        ids = arrays.get("ids")
        n0 = n_initial(sim)
        if ids is not None and len(ids) != n0:  # particles removed (they left the domain)
            _remove_as_checkpointed(sim, ids, n0)
        s.x, s.v, s.p = (arrays["state_x"].copy(), arrays["state_v"].copy(),
                         arrays["state_p"].copy())
        s.t = float(arrays["state_t"])
        s.step = int(meta["step"])
        sim.records = {k: arrays[f"rec{i}"].tolist() for i, k in enumerate(meta["records"])}
        sim.diag_records = {k: arrays[f"diag{i}"].tolist()
                            for i, k in enumerate(meta["diagnostics"])}
        times = arrays["snap_times"]
        sim.snap_times = times.tolist()
        sim.snap_flags = arrays["snap_flags"].astype(int).tolist()
        snap_keys = meta.get("snapshot_vars", list(SNAPSHOT_VARS))
        sim.snapshots = [{k: arrays[f"snap_{k}"][i].copy() for k in snap_keys}
                         for i in range(len(times))]
        if "state_surface" in arrays:
            s.surface = arrays["state_surface"].copy()
        if version >= 2:
            fs_keys = meta["fs_records"]
            if list(getattr(sim, "fs_records", {})) != fs_keys:
                raise ValueError(f"free-surface records {fs_keys} in the checkpoint, "
                                 f"{list(getattr(sim, 'fs_records', {}))} in the run")
            sim.fs_records = {k: [int(v) for v in arrays[f"fs{i}"]]
                              for i, k in enumerate(fs_keys)}
            n_probes = len(probes) if probes is not None else 0
            if int(meta["n_probes"]) != n_probes:
                raise ValueError(f"{meta['n_probes']} probes in the checkpoint, "
                                 f"{n_probes} in the run")
            if n_probes:
                probes.records = {k: list(arrays[f"probe_{k}"].copy())
                                  for k in ("p", "u", "v")}
        sim._unconverged = int(meta["unconverged"])
        sim._next_snap = int(meta["next_snap"])
        sim._last_dt = float(meta["last_dt"])
        sim.wall_seconds = float(meta["wall_seconds"])
        sim.resumed_at = [*meta["resumed_at"], int(meta["step"])]
        # the stepper: its Verlet list rebuilt where it was built, warm-start history back
        _restore_object(sim.stepper, _unpack(meta["stepper"], arrays, s, sim.stepper))
        sim.stepper.dt = float(meta["stepper_dt"])
        # the solver: fresh, set up with the checkpointed matrix, plain attributes back
        sim.replace_solver(registry.create("solvers", sim.cfg.solver.name,
                                           **sim.cfg.plugin_params("solver")))
        solver_state = _unpack(meta["solver"], arrays, s)
        _restore_object(sim.solver, solver_state)
        if meta["solver_matrix"] is not None:
            A = sp.csr_matrix((arrays["solverA_data"], arrays["solverA_indices"],
                               arrays["solverA_indptr"]), shape=tuple(meta["solver_matrix"]))
            outer = np.random.get_state()
            from .stepper import BLAS_THREADS, blas_threads

            try:  # the random numbers the original set-up drew, drawn again
                if meta.get("solver_setup_rng") is not None:
                    np.random.set_state(_unpack_legacy_rng(meta["solver_setup_rng"], arrays))
                # with the BLAS threads of the step, where the original set-up ran (the
                # coarse level's dense pseudo-inverse is a LAPACK call whose round-off
                # depends on the thread count once the level has a few hundred rows)
                with blas_threads(BLAS_THREADS):
                    sim.solver.setup(A)
            finally:
                np.random.set_state(outer)
            _restore_object(sim.solver, solver_state)
        sim._np_rng_state = _unpack_legacy_rng(meta["global_rng"], arrays)
        _restore_object(sim.scene, _unpack(meta["scene"], arrays, s, sim.scene))
        if meta.get("rng") is not None:
            sim.rng = _decode(meta["rng"])
    except (KeyError, ValueError, TypeError, IndexError) as exc:
        raise CheckpointError(f"{where} is incomplete or inconsistent: "
                              f"{type(exc).__name__}: {exc}") from None
