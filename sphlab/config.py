"""Run configuration: YAML in, validated and resolved configuration out.

Validation is done by pydantic models (unknown keys forbidden, types and ranges checked);
plugin sections are checked against the plugin's constructor. Every problem is reported as
a :class:`ConfigError` naming the dotted key, the value and the accepted choices.
"""

from __future__ import annotations

import copy
import inspect
import math
import re
import reprlib
import typing
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, field_validator

from . import registry
from .compat import check_compatible
from .correction import TWO_SCALE_INNER


class ConfigError(ValueError):
    """Bad input: the message names the key, the value and what is accepted."""


class _NoBoolNumbers(BaseModel):
    @field_validator("*", mode="before")
    @classmethod
    def _no_bool_numbers(cls, v: Any, info: Any) -> Any:
        """pydantic's lax mode reads ``true`` as 1 for int and float fields: refuse it."""
        if isinstance(v, bool):
            ann = cls.model_fields[info.field_name].annotation
            if ann in (int, float):
                raise ValueError(f"must be a number, not the boolean {v}")
        return v


class _Strict(_NoBoolNumbers):
    model_config = ConfigDict(extra="forbid", validate_default=True)


def _finite(v: float) -> float:
    if v is not None and not math.isfinite(v):
        raise ValueError("must be a finite number")
    return v


def _finite_or_pass(v: Any) -> Any:
    """Before validation: refuse NaN/Inf floats (other inputs go on to the type check)."""
    if isinstance(v, float) and not math.isfinite(v):
        raise ValueError("must be a finite number")
    return v


def _not_nan(v: float) -> float:
    if v is not None and math.isnan(v):
        raise ValueError("must be a number, not NaN (.inf switches the check off)")
    return v


class ParticlesCfg(_Strict):
    n: int = Field(14273, ge=16, le=20_000_000, description="target particle count")


class TimeCfg(_Strict):
    dt: float = Field(0.001, gt=0.0, description="time step (s)")
    t_end: float = Field(20.0, gt=0.0, description="end time (s)")
    output_every: float = Field(0.5, gt=0.0, description="snapshot interval (s)")
    record_every: int = Field(1, ge=1, description="record the time series every k steps")
    adaptive: bool = Field(False, description="choose dt each step (CFL, viscous, body-force "
                           "limits; time.dt is then the largest step)")
    cfl: float = Field(0.25, gt=0.0, le=1.0, description="CFL safety factor (adaptive dt)")
    scheme: Literal["first_order", "richardson"] = Field(
        "first_order", description="time integration: first_order (the chapter's projection "
        "step) or richardson (each step extrapolated from one step of dt and two of dt/2: "
        "second order in dt, three step evaluations)")
    _fin = field_validator("dt", "t_end", "output_every")(_finite)


class PhysicsCfg(_Strict):
    viscosity: float = Field(0.00118, ge=0.0, description="viscosity (see viscosity_kind)")
    gravity: float = Field(0.0, ge=0.0, description="magnitude of gravity (length/s^2)")
    viscosity_kind: Literal["dynamic", "kinematic"] = "dynamic"
    _fin = field_validator("viscosity", "gravity")(_finite)


class NumericsCfg(_Strict):
    divergence_weight: Literal["volume", "mass"] = "volume"
    pressure_gradient: Literal["harmonic", "difference", "symmetric"] = "harmonic"
    boundary_layer: float = Field(0.0, ge=0.0, description="Dirichlet layer (units of dx)")
    viscosity_eta: float = Field(
        0.0, ge=0.0, description="eta^2 = viscosity_eta h^2 added to |r_ij|^2 in the Morris "
        "viscous term (0: the chapter's form; Morris et al. 1997 use 0.01)")
    geometry: Literal["predicted", "current"] = "predicted"
    two_phase: Literal["auto", "always"] = "auto"
    interface_density: Literal["mean", "segment"] = Field(
        "mean", description="two fluids: a pair's density across the interface in the PPE "
        "and the harmonic gradient, the mean (rho_i + rho_j)/2 or integrated along the pair")
    pair_backend: Literal["auto", "numpy", "numba"] = Field(
        "auto", description="the fused step's pair loops: numba (compiled, pip install "
        "'sphlab[fast]'), numpy, or auto (numba when installed); equal to round-off")
    threads: int | None = Field(
        None, ge=0, description="threads of the compiled neighbour search and pair loops "
        "(numba): unset = the environment variable SPHLAB_THREADS, else 1; 0 = all cores; "
        "the results do not depend on it")
    gradient_correction: Literal["none", "renormalised"] = Field(
        "none", description="kernel-gradient correction L_i = M_i^-1 (Bonet & Lok 1999) of "
        "the divergence, the pressure gradient and the shift's velocity gradients")
    viscous_term: Literal["morris", "consistent", "consistent_two_scale"] = Field(
        "morris", description="viscous term: Morris et al. 1997 (the chapter's) | the "
        "second-order consistent Laplacian (fatehi_manzari) on each velocity component | "
        "that Laplacian extrapolated in the smoothing length from h and viscous_inner_h h "
        "(its O(h^2) kernel smoothing cancelled)")
    viscous_inner_h: float = Field(
        TWO_SCALE_INNER, gt=0.0, lt=1.0, description="consistent_two_scale: the inner smoothing "
        "length as a fraction of h (default 1/1.3: the particle spacing at h/dx = 1.3)")
    divergence_wall_images: Literal["ghosts", "slip"] = Field(
        "ghosts", description="velocity of the wall images in the PPE's divergence of v*: "
        "the wall treatment's (ghosts) | the free-slip mirror of the source's (slip: the "
        "no-slip mirror field, not divergence-free, left out of the PPE; the viscous term "
        "keeps the ghosts; same bits on free-slip and periodic sides)")

    @field_validator("pair_backend")
    @classmethod
    def _backend_installed(cls, v: str) -> str:
        from .pairloops import resolve

        resolve(v)  # 'numba' without numba installed: the message names the way out
        return v


class ShiftingCfg(_Strict):
    method: Literal["none", "xu", "fickian"] = "none"
    coefficient: float = Field(0.0, ge=0.0, description="0 = the method's default")
    positions: Literal["step", "new"] = Field(
        "step", description="geometry of the shift: the step's pairs (at x*) or the new "
        "positions x^{n+1} (one more pass over the pairs)")
    interface: Literal["tangential", "free"] = Field(
        "free", description="two fluids: drop the shift's component normal to the "
        "interface (tangential) or not (free)")
    wall_images: Literal["ghosts", "slip"] = Field(
        "ghosts", description="velocity of the wall images in the shift's correction "
        "(dr . grad) v: the wall treatment's (ghosts) | the free-slip mirror of the "
        "source's (slip: no unresolved no-slip jump extrapolated; same bits on free-slip "
        "and periodic sides)")


class FreeSurfaceCfg(_Strict):
    """Free-surface detection and the Dirichlet PPE (sphlab.free_surface)."""

    detection: Literal["none", "divergence", "eigenvalue"] = Field(
        "none", description="surface criterion: divergence of position (Lind et al. 2012) "
        "| smallest eigenvalue of the moment matrix (Doring 2005, Marrone et al. 2010) | "
        "none (every side a wall: pure-Neumann PPE)")
    threshold: float | None = Field(None, gt=0.0, description="surface where the "
                                    "criterion is below it; null: 1.5 (divergence), 0.65 "
                                    "(eigenvalue)")
    kernel_sum_min: float = Field(0.6, ge=0.0, le=1.0, description="also surface where "
                                  "sum_j V_j W_ij (itself included) is below it")
    ambient_pressure: float = Field(0.0, description="p on the surface particles (Pa)")
    shifting: Literal["tangential", "free"] = Field(
        "tangential", description="shift of the surface particles and their neighbours: "
        "along the surface only (Lind et al. 2012) | unchanged")
    clip_tension: bool = Field(False, description="set p below ambient_pressure to it "
                               "after the solve (no tension in the liquid)")
    scan: bool | None = Field(None, description="test the candidates with the scan "
                              "region of Marrone et al. 2010 (null: with eigenvalue)")
    gradient: Literal["near", "surface", "plain"] = Field(
        "near", description="renormalised pressure gradient M^-1 (1/rho) grad p on the "
        "surface particles and their neighbours | on the surface particles | nowhere")
    _fin = field_validator("threshold", "ambient_pressure")(_finite)


class ProbeCfg(_Strict):
    """A point where pressure and / or velocity are sampled every recorded step."""

    position: tuple[float, float] = Field(description="[x, y] (m)")
    quantities: list[Literal["pressure", "velocity"]] = Field(
        default_factory=lambda: ["pressure", "velocity"], min_length=1)
    name: str | None = Field(None, description="label (default probe_<k>)")


class ChecksCfg(_Strict):
    cfl_max: float = Field(2.0, gt=0.0, description="stop when max|v| dt / dx exceeds it")
    density_error_max: float = Field(1.0, gt=0.0, description="stop past this density error")
    solver_failures_max: int = Field(20, ge=1, description="consecutive unconverged solves")
    outside_tolerance: float = Field(0.5, ge=0.0, description="units of dx beyond a wall")
    energy_growth_max: float = Field(
        10.0, gt=1.0, description="stop when the kinetic energy exceeds this multiple of the "
        "energy available to the flow (initial kinetic + M g H + M U_wall^2 / 2)")
    energy_gain_max: float = Field(
        0.1, gt=0.0, description="flows with no energy input (no moving wall or body, no "
        "body force along a periodic side): stop when the mechanical energy (kinetic + "
        "potential) exceeds its initial value by this fraction of the initial energy "
        "above the box's lowest point")
    _nonan = field_validator("cfl_max", "density_error_max", "outside_tolerance",
                             "energy_growth_max", "energy_gain_max")(_not_nan)


class CheckpointCfg(_Strict):
    """When a run writes its checkpoint (and flushes its dataset); 0 switches a trigger off."""

    every_steps: int = Field(1000, ge=0, description="checkpoint every k steps (0 = off)")
    every_minutes: float = Field(10.0, ge=0.0,
                                 description="checkpoint every m wall-clock minutes (0 = off)")
    _fin = field_validator("every_minutes")(_finite)


class KernelCfg(_NoBoolNumbers):
    model_config = ConfigDict(extra="allow")
    name: str = "cubic_spline"
    h_ratio: float = Field(1.3, ge=0.5, le=4.0, description="h / mean particle spacing")
    _fin = field_validator("h_ratio", mode="before")(_finite_or_pass)


class PluginCfg(BaseModel):
    model_config = ConfigDict(extra="allow")
    name: str


class RunConfig(_Strict):
    scene: PluginCfg
    particles: ParticlesCfg = ParticlesCfg()
    time: TimeCfg = TimeCfg()
    physics: PhysicsCfg = PhysicsCfg()
    kernel: KernelCfg = KernelCfg()
    laplacian: PluginCfg = PluginCfg(name="cleary_monaghan")
    solver: PluginCfg = PluginCfg(name="pyamg_cg")
    boundary: PluginCfg = PluginCfg(name="hydrostatic_ghosts")
    numerics: NumericsCfg = NumericsCfg()
    shifting: ShiftingCfg = ShiftingCfg()
    free_surface: FreeSurfaceCfg = FreeSurfaceCfg()
    probes: list[ProbeCfg] = Field(default_factory=list)
    checks: ChecksCfg = ChecksCfg()
    checkpoint: CheckpointCfg = CheckpointCfg()
    seed: int = Field(0, ge=0)

    def plugin_params(self, section: str) -> dict[str, Any]:
        cfg = getattr(self, section)
        params = dict(cfg.model_extra or {})
        return params


# --------------------------------------------------------------------------- helpers
def _fmt_loc(loc: tuple) -> str:
    return ".".join(str(p) for p in loc)


_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxstring, _REPR.maxother = 2, 60, 60
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = _REPR.maxset = 4


def short_repr(value: Any) -> str:
    """A bounded repr of a user value for error messages (junk can be huge or deep)."""
    try:
        return _REPR.repr(value)
    except Exception:  # a value whose repr fails is still reported by its type
        return f"<{type(value).__name__}>"


def _accepted_keys(parent: tuple) -> str:
    model: Any = RunConfig
    try:
        for p in parent:
            model = model.model_fields[p].annotation
        return ", ".join(model.model_fields)
    except (KeyError, AttributeError, TypeError):
        return "(see INTERFACE.md)"


def format_validation_error(exc: ValidationError) -> str:
    lines = []
    for err in exc.errors():
        key = _fmt_loc(err["loc"]) or "(top level)"
        val = err.get("input")
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            accepted = _accepted_keys(tuple(err["loc"][:-1]))
            lines.append(f"{key}: unknown key; accepted keys here: {accepted}")
            continue
        if err["type"] == "missing":
            lines.append(f"{key}: missing")
            continue
        if err["type"] in ("model_type", "dict_type"):  # not pydantic's internal class name
            plugin = " and the plugin's parameters (sphlab plugins)" if key in \
                registry.SECTION_GROUP else ""
            lines.append(f"{key} = {short_repr(val)}: must be a section (a mapping of "
                         f"keys); accepted keys: {_accepted_keys(tuple(err['loc']))}{plugin}")
            continue
        lines.append(f"{key} = {short_repr(val)}: {msg}")
    return "invalid configuration:\n  " + "\n  ".join(lines)


def set_dotted(d: dict, key: str, value: Any) -> None:
    parts = key.split(".")
    cur = d
    for p in parts[:-1]:
        nxt = cur.get(p)
        if nxt is None:
            nxt = cur[p] = {}
        if not isinstance(nxt, dict):
            raise ConfigError(f"{key}: {p!r} is not a section (it is {nxt!r})")
        cur = nxt
    cur[parts[-1]] = value


def get_dotted(d: dict, key: str, default: Any = None) -> Any:
    cur: Any = d
    for p in key.split("."):
        if not isinstance(cur, dict) or p not in cur:
            return default
        cur = cur[p]
    return cur


def parse_set(items: list[str] | None) -> dict[str, Any]:
    """``KEY=VALUE`` strings to a mapping, values parsed as YAML scalars (safe loader)."""
    out: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. time.t_end=2")
        k, _, v = item.partition("=")
        k = k.strip()
        if not k:
            raise ConfigError(f"--set {item!r}: empty key")
        try:
            out[k] = yaml.safe_load(v) if v.strip() else None
        except yaml.YAMLError as exc:
            raise ConfigError(f"--set {k}: value {v!r} is not a YAML scalar: {exc}") from None
    return out


def load_yaml(path: str | Path, kind: str = "configuration",
              require_mapping: bool = True) -> Any:
    """Read a YAML file with the safe loader (a mapping unless ``require_mapping`` is
    False: the caller then checks the shape itself); ``kind`` names the file in errors."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{kind} file {str(p)!r} does not exist")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML: {exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not a text file") from None
    except RecursionError:
        raise ConfigError(f"{p}: YAML nested too deeply to be a configuration") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot be read: {exc.strerror or exc}") from None
    if not require_mapping:
        return data
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: the top level must be a mapping of sections, got "
                          f"{type(data).__name__}")
    return data


def _deep_merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def resolve(raw: dict, overrides: dict[str, Any] | None = None, quick: bool = False
            ) -> RunConfig:
    """Scene defaults < the YAML < ``--quick`` < ``--set`` overrides, then validation."""
    if not isinstance(raw, dict):
        raise ConfigError("the configuration must be a mapping of sections")
    data = copy.deepcopy(raw)
    scene = data.get("scene")
    for k, v in (overrides or {}).items():
        if k == "scene.name":
            scene = {**(scene if isinstance(scene, dict) else {}), "name": v}
    if isinstance(scene, str):
        scene = {"name": scene}
        data["scene"] = scene
    if not isinstance(scene, dict) or "name" not in scene:
        raise ConfigError("scene.name: missing; give a registered scene, e.g. "
                          "scene: {name: vortex_spindown}; installed scenes: "
                          + ", ".join(registry.list_plugins("scenes")))
    if not isinstance(scene["name"], str):
        raise ConfigError(f"scene.name = {short_repr(scene['name'])}: must be a string")
    scene_cls = _plugin_class("scene", scene["name"])
    base: dict = {}
    for k, v in scene_cls.defaults.items():
        set_dotted(base, k, v)
    data = _deep_merge(base, data)
    if quick:
        for k, v in scene_cls.quick.items():
            set_dotted(data, k, v)
    file_sections = {sec: dict(data[sec]) for sec in registry.SECTION_GROUP
                     if isinstance(data.get(sec), dict)}
    for k, v in (overrides or {}).items():
        set_dotted(data, k, v)
    _drop_stale_plugin_keys(data, file_sections, overrides or {})
    if get_dotted(data, "numerics.ghost_velocity") is not None:
        raise ConfigError(
            f"numerics.ghost_velocity = {short_repr(get_dotted(data, 'numerics.ghost_velocity'))}"
            ": moved to the wall treatment; give boundary: {name: mirror_ghosts, "
            "tangential: wall|mirror} (normal: antisymmetric|wall, pressure: "
            "neumann|hydrostatic)")
    for section in ("laplacian", "solver", "boundary"):  # `solver: {rtol: ..}` tunes the default
        sec = data.get(section)
        if isinstance(sec, dict) and "name" not in sec:
            sec["name"] = RunConfig.model_fields[section].default.name
    try:
        cfg = RunConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc)) from None
    # plugin sections: names and parameters
    for section in ("kernel", "laplacian", "solver", "scene", "boundary"):
        group = registry.SECTION_GROUP[section]
        name = getattr(cfg, section).name
        cls = _plugin_class(section, name)
        accepted = cls.param_defaults()
        for key in cfg.plugin_params(section):
            if key not in accepted:
                shown = key if isinstance(key, str) else short_repr(key)
                raise ConfigError(
                    f"{section}.{shown}: unknown key for {section} {name!r}; accepted: "
                    + ", ".join(["name"] + (["h_ratio"] if section == "kernel" else [])
                                + list(accepted)))
        params = _validate_plugin_params(section, cls, cfg.plugin_params(section))
        getattr(cfg, section).__pydantic_extra__.update(params)
        try:
            registry.create(group, name, **params).get_params()  # stored under own names
        except Exception as exc:  # the plugin's own validation: report, never a traceback
            raise ConfigError(_plugin_error(section, name, params, exc)) from None
    try:  # the solver must solve what the Laplacian assembles (sphlab.compat)
        check_compatible(_plugin_class("laplacian", cfg.laplacian.name),
                         _plugin_class("solver", cfg.solver.name),
                         _plugin_class("boundary", cfg.boundary.name))
    except ValueError as exc:
        raise ConfigError(f"solver.name = {short_repr(cfg.solver.name)}: {exc}") from None
    if cfg.plugin_params("scene").get("obstacles") and not getattr(
            _plugin_class("boundary", cfg.boundary.name), "curved", False):
        curved = sorted(n for n, c in registry.list_plugins("boundaries").items()
                        if getattr(c, "curved", False))
        raise ConfigError(f"boundary.name = {short_repr(cfg.boundary.name)}: cannot wall "
                          f"the scene's obstacles (scene.obstacles); accepted: "
                          f"{', '.join(curved)}")
    if cfg.time.dt > cfg.time.t_end:
        raise ConfigError(f"time.dt = {cfg.time.dt}: larger than time.t_end = {cfg.time.t_end}")
    return cfg


def _drop_stale_plugin_keys(data: dict, file_sections: dict[str, dict],
                            overrides: dict[str, Any]) -> None:
    """``--set solver.name=gmres_ilu`` switches plugins: the file's keys of that section
    that the new plugin does not take (``sweep`` of pyamg_rs) are dropped; keys the new
    plugin takes (``rtol``) and keys given with ``--set`` are kept."""
    for section, before in file_sections.items():
        new_name = overrides.get(f"{section}.name")
        if section == "scene" or new_name is None or new_name == before.get("name"):
            continue
        try:
            accepted = set(_plugin_class(section, str(new_name)).param_defaults())
        except ConfigError:
            continue  # reported by the validation below
        given = {k.split(".", 1)[1] for k in overrides if k.startswith(section + ".")}
        sec = data.get(section)
        for key in list(before):
            if key != "name" and key not in accepted and key not in given and \
                    not (section == "kernel" and key == "h_ratio"):
                sec.pop(key, None)


def _plugin_class(section: str, name: str) -> type:
    """The plugin class of a section's ``name``; any failure (unknown name, a ``module:Class``
    that does not import) is a :class:`ConfigError` naming ``<section>.name``."""
    group = registry.SECTION_GROUP[section]
    try:
        return registry.get_plugin_class(group, name)
    except registry.PluginError as exc:
        raise ConfigError(f"{section}.name: {exc}") from None
    except Exception as exc:  # importing a module:Class can raise anything
        raise ConfigError(f"{section}.name = {short_repr(name)}: cannot load it: "
                          f"{type(exc).__name__}: {exc}") from None


def _plugin_error(section: str, name: str, params: dict[str, Any], exc: Exception) -> str:
    """A plugin constructor's error, keyed ``section.param`` when it names one parameter
    (``length must be > 0`` -> ``scene.length: ...``)."""
    msg = str(exc) or type(exc).__name__
    named = [k for k in params if isinstance(k, str) and re.search(rf"\b{re.escape(k)}\b", msg)]
    key = f"{section}.{named[0]}" if len(named) == 1 else section
    return f"{key}: {msg} ({section} {name})"


def _param_types(cls: type) -> dict[str, Any]:
    """Annotated (or default-inferred) types of a plugin's constructor parameters."""
    try:
        hints = typing.get_type_hints(cls.__init__)
    except Exception:  # unresolvable annotations: fall back to the defaults' types
        hints = {}
    out: dict[str, Any] = {}
    for pname, default in cls.param_defaults().items():
        if pname in hints:
            out[pname] = hints[pname]
        elif default is not inspect.Parameter.empty and default is not None and type(
                default) in (bool, int, float, str):
            out[pname] = float if type(default) is int else type(default)
    return out


_LAX = ConfigDict(allow_inf_nan=False)


def _validate_plugin_params(section: str, cls: type, params: dict[str, Any]
                            ) -> dict[str, Any]:
    """Check each plugin parameter against the constructor's annotation (pydantic, lax:
    ``"1e-8"`` is read as a float, ``true`` is not a number, NaN/Inf are refused);
    returns the converted values. Parameters whose annotation pydantic cannot handle
    (arrays, callables) are passed through for the plugin to check."""
    types = _param_types(cls)
    out = dict(params)
    for key, value in params.items():
        ann = types.get(key)
        if ann is None or ann is typing.Any:
            continue
        try:
            adapter = TypeAdapter(ann, config=_LAX)
        except Exception:
            continue
        if isinstance(value, bool) and ann in (int, float):
            raise ConfigError(f"{section}.{key} = {value!r}: must be a number, not a boolean")
        try:
            out[key] = adapter.validate_python(value)
        except ValidationError as exc:
            msg = "; ".join(e["msg"] for e in exc.errors())
            raise ConfigError(f"{section}.{key} = {short_repr(value)}: {msg} (the "
                              f"{section} {cls.__name__} takes {_type_name(ann)})") from None
    return out


def _type_name(ann: Any) -> str:
    return getattr(ann, "__name__", None) or str(ann).replace("typing.", "")


def load(path: str | Path, overrides: dict[str, Any] | None = None, quick: bool = False
         ) -> RunConfig:
    """Load, merge and validate a run configuration file."""
    return resolve(load_yaml(path), overrides, quick)


def to_yaml(cfg: RunConfig) -> str:
    """The resolved configuration as YAML (stored in dataset attributes)."""
    return yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False)
