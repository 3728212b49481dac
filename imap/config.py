"""YAML configs with Hydra-style defaults lists, interpolation and dotted overrides (OmegaConf).

A config file may start with a ``defaults`` list naming other files of the same directory (without
``.yaml``); they are merged in order, then the file itself (where ``_self_`` stands, default last),
then the command-line overrides (``train.frames=200000 env.num_envs=4``). The merged config is in
struct mode against the schema of ``conf/base.yaml``: an unknown key fails at once with the list of
valid keys, and a value of the wrong type fails with the expected type.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from omegaconf import DictConfig, ListConfig, OmegaConf
from omegaconf.errors import ConfigKeyError, OmegaConfBaseException


class ConfigError(ValueError):
    """A config could not be loaded: what was wrong and what is allowed."""


def _load_tree(path: Path, seen: tuple[Path, ...] = ()) -> DictConfig:
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    if path in seen:
        raise ConfigError(f"defaults cycle: {' -> '.join(str(p) for p in (*seen, path))}")
    try:
        own = OmegaConf.load(path)
    except Exception as err:  # YAML syntax errors
        raise ConfigError(f"cannot parse {path}: {err}") from None
    if not isinstance(own, DictConfig):
        raise ConfigError(f"{path} must hold a mapping at the top level")
    defaults = own.pop("defaults", None) if "defaults" in own else None
    if defaults is None:
        return own
    if not isinstance(defaults, ListConfig):
        raise ConfigError(f"'defaults' in {path} must be a list of config names")
    parts: list[DictConfig] = []
    placed_self = False
    for item in defaults:
        if item == "_self_":
            parts.append(own)
            placed_self = True
            continue
        if not isinstance(item, str):
            raise ConfigError(f"defaults entries in {path} must be names of files next to it, got {item!r}")
        parts.append(_load_tree(path.parent / f"{item}.yaml", (*seen, path)))
    if not placed_self:
        parts.append(own)
    return OmegaConf.merge(*parts)


def _valid_keys(cfg: DictConfig, prefix: str = "") -> list[str]:
    out = []
    for k, v in cfg.items_ex(resolve=False) if hasattr(cfg, "items_ex") else cfg.items():
        name = f"{prefix}{k}"
        if isinstance(v, DictConfig):
            out.extend(_valid_keys(v, name + "."))
        else:
            out.append(name)
    return out


def load_config(path: str | Path, overrides: Sequence[str] = (), schema: str | Path | None = None) -> DictConfig:
    """Load ``path`` with its defaults, apply ``key=value`` overrides, resolve interpolations.

    Args:
        path: the YAML file.
        overrides: dotted ``key=value`` strings (OmegaConf dotlist syntax).
        schema: the file whose keys are the valid ones (default: ``base.yaml`` beside ``path``,
            if it exists).

    Raises:
        ConfigError: for a missing file, an unknown key or a wrong type.
    """
    path = Path(path)
    cfg = _load_tree(path)
    schema_path = Path(schema) if schema is not None else path.parent / "base.yaml"
    base = _load_tree(schema_path) if schema_path.is_file() else OmegaConf.create(cfg)
    OmegaConf.set_struct(base, True)
    try:
        merged = OmegaConf.merge(base, cfg)
    except OmegaConfBaseException as err:
        raise ConfigError(_explain(err, base, path)) from None
    bad = [o for o in overrides if "=" not in o]
    if bad:
        raise ConfigError(f"overrides must look like key=value, got {bad}")
    try:
        merged = OmegaConf.merge(merged, OmegaConf.from_dotlist(list(overrides)))
        OmegaConf.resolve(merged)
    except OmegaConfBaseException as err:
        raise ConfigError(_explain(err, base, "the command line")) from None
    _check_types(merged, base)
    return merged


_TYPE_NAMES = {bool: "true/false", int: "an integer", float: "a number", str: "a string", list: "a list"}


def _check_types(cfg: DictConfig, base: DictConfig, prefix: str = "") -> None:
    """Every value must have the type of its default in the schema (ints are fine for floats;
    a null default or a string default that names a choice accepts a string or a list)."""
    for key in base.keys():
        b, v = base[key], cfg[key]
        name = f"{prefix}{key}"
        if isinstance(b, DictConfig):
            if not isinstance(v, DictConfig):
                raise ConfigError(f"config key {name} must be a mapping, got {v!r}")
            _check_types(v, b, name + ".")
            continue
        if b is None or v is None:
            continue
        if isinstance(b, ListConfig):
            b = []
        if isinstance(v, ListConfig):
            v = list(v)
        expected = type(b)
        ok = (isinstance(v, bool) if expected is bool else
              (isinstance(v, int) and not isinstance(v, bool)) if expected is int else
              (isinstance(v, (int, float)) and not isinstance(v, bool)) if expected is float else
              isinstance(v, (str, list)) if expected is str else isinstance(v, expected))
        if not ok:
            raise ConfigError(f"config key {name} must be {_TYPE_NAMES.get(expected, expected.__name__)}, got {v!r}")


def _explain(err: OmegaConfBaseException, base: DictConfig, where) -> str:
    key = getattr(err, "full_key", None) or getattr(err, "key", None)
    if isinstance(err, ConfigKeyError) or "not in struct" in str(err):
        valid = _valid_keys(base)
        parent = str(key).rsplit(".", 1)[0] if key and "." in str(key) else ""
        near = [v for v in valid if parent and v.startswith(parent + ".")] or valid
        return f"unknown config key {key!r} in {where}. Valid keys: {', '.join(near)}"
    msg = str(err).splitlines()[0]
    return f"invalid config value for {key!r} in {where}: {msg}"


def to_container(cfg: DictConfig) -> dict:
    """A plain, resolved dict of ``cfg``."""
    return OmegaConf.to_container(cfg, resolve=True)
