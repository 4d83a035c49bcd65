"""Run configuration: YAML in, validated and resolved configuration out.

Validation is done by pydantic models (unknown keys forbidden, types and ranges checked);
plugin sections are checked against the plugin's constructor. Every problem is reported as
a :class:`ConfigError` naming the dotted key, the value and the accepted choices.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from . import registry


class ConfigError(ValueError):
    """Bad input: the message names the key, the value and what is accepted."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_default=True)


def _finite(v: float) -> float:
    if v is not None and not math.isfinite(v):
        raise ValueError("must be a finite number")
    return v


class ParticlesCfg(_Strict):
    n: int = Field(14273, ge=16, le=20_000_000, description="target particle count")


class TimeCfg(_Strict):
    dt: float = Field(0.001, gt=0.0, description="time step (s)")
    t_end: float = Field(20.0, gt=0.0, description="end time (s)")
    output_every: float = Field(0.5, gt=0.0, description="snapshot interval (s)")
    record_every: int = Field(1, ge=1, description="record the time series every k steps")
    _fin = field_validator("dt", "t_end", "output_every")(_finite)


class PhysicsCfg(_Strict):
    viscosity: float = Field(0.00118, ge=0.0, description="viscosity (see viscosity_kind)")
    gravity: float = Field(0.0, ge=0.0, description="magnitude of gravity (length/s^2)")
    viscosity_kind: Literal["dynamic", "kinematic"] = "dynamic"
    _fin = field_validator("viscosity", "gravity")(_finite)


class NumericsCfg(_Strict):
    divergence_weight: Literal["volume", "mass"] = "volume"
    pressure_gradient: Literal["difference", "symmetric"] = "difference"
    ghost_velocity: Literal["wall", "mirror"] = "wall"
    boundary_layer: float = Field(0.0, ge=0.0, description="Dirichlet layer (units of dx)")
    viscosity_eta: float = Field(0.01, ge=0.0, description="eta^2 = viscosity_eta h^2")
    geometry: Literal["predicted", "current"] = "predicted"
    two_phase: Literal["auto", "always"] = "auto"


class ShiftingCfg(_Strict):
    method: Literal["none", "xu", "fickian"] = "none"
    coefficient: float = Field(0.0, ge=0.0, description="0 = the method's default")


class ChecksCfg(_Strict):
    cfl_max: float = Field(2.0, gt=0.0, description="stop when max|v| dt / dx exceeds it")
    density_error_max: float = Field(1.0, gt=0.0, description="stop past this density error")
    solver_failures_max: int = Field(20, ge=1, description="consecutive unconverged solves")
    outside_tolerance: float = Field(0.5, ge=0.0, description="units of dx beyond a wall")


class KernelCfg(BaseModel):
    model_config = ConfigDict(extra="allow")
    name: str = "cubic_spline"
    h_ratio: float = Field(1.3, ge=0.5, le=4.0, description="h / mean particle spacing")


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
    numerics: NumericsCfg = NumericsCfg()
    shifting: ShiftingCfg = ShiftingCfg()
    checks: ChecksCfg = ChecksCfg()
    seed: int = Field(0, ge=0)

    def plugin_params(self, section: str) -> dict[str, Any]:
        cfg = getattr(self, section)
        params = dict(cfg.model_extra or {})
        return params


# --------------------------------------------------------------------------- helpers
def _fmt_loc(loc: tuple) -> str:
    return ".".join(str(p) for p in loc)


def format_validation_error(exc: ValidationError) -> str:
    lines = []
    for err in exc.errors():
        key = _fmt_loc(err["loc"])
        val = err.get("input")
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            parent = err["loc"][:-1]
            model = RunConfig
            for p in parent:
                model = model.model_fields[p].annotation
            accepted = ", ".join(model.model_fields)
            msg = f"unknown key; accepted keys here: {accepted}"
            lines.append(f"{key}: {msg}")
            continue
        lines.append(f"{key} = {val!r}: {msg}")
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


def load_yaml(path: str | Path) -> dict:
    """Read a YAML mapping with the safe loader."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"configuration file {str(p)!r} does not exist")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML: {exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not a text file") from None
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
        raise ConfigError(f"scene.name = {scene['name']!r}: must be a string")
    try:
        scene_cls = registry.get_plugin_class("scenes", scene["name"])
    except registry.PluginError as exc:
        raise ConfigError(f"scene.name: {exc}") from None
    base: dict = {}
    for k, v in scene_cls.defaults.items():
        set_dotted(base, k, v)
    data = _deep_merge(base, data)
    if quick:
        for k, v in scene_cls.quick.items():
            set_dotted(data, k, v)
    for k, v in (overrides or {}).items():
        set_dotted(data, k, v)
    try:
        cfg = RunConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc)) from None
    # plugin sections: names and parameters
    for section in ("kernel", "laplacian", "solver", "scene"):
        group = registry.SECTION_GROUP[section]
        name = getattr(cfg, section).name
        try:
            cls = registry.get_plugin_class(group, name)
        except registry.PluginError as exc:
            raise ConfigError(f"{section}.name: {exc}") from None
        accepted = cls.param_defaults()
        for key in cfg.plugin_params(section):
            if key not in accepted:
                raise ConfigError(
                    f"{section}.{key}: unknown key for {section} {name!r}; accepted: "
                    + ", ".join(["name"] + (["h_ratio"] if section == "kernel" else [])
                                + list(accepted)))
        try:
            registry.create(group, name, **cfg.plugin_params(section))
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{section}: {exc}") from None
    if cfg.time.dt > cfg.time.t_end:
        raise ConfigError(f"time.dt = {cfg.time.dt}: larger than time.t_end = {cfg.time.t_end}")
    return cfg


def load(path: str | Path, overrides: dict[str, Any] | None = None, quick: bool = False
         ) -> RunConfig:
    """Load, merge and validate a run configuration file."""
    return resolve(load_yaml(path), overrides, quick)


def to_yaml(cfg: RunConfig) -> str:
    """The resolved configuration as YAML (stored in dataset attributes)."""
    return yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False)
