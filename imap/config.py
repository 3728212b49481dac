"""YAML configs composed by Hydra, checked against a strict schema (``conf/base.yaml``).

A config file is a Hydra primary config: its ``defaults`` list names other configs of the same
directory (``base``, ``interact_nav``) and options of config groups (``reward: nav``,
``model: masked``, ``loss: vtrace``), merged in order, the file itself where ``_self_`` stands (by
default last). Command-line overrides use Hydra's grammar: ``train.frames=200000``, ``group=option``,
``+group=option`` (a group not in the defaults list), ``++key=value``, ``~key`` (back to the
schema's default), ``key=[a,b]``; a sweep (``seed=0,1``) needs ``-m`` (:mod:`imap.conf_compose`).

The composed config is merged in struct mode into the schema of ``conf/base.yaml``: an unknown key
fails at once with the list of valid keys, and a value of the wrong type fails with the expected
type (Hydra alone would accept ``train.frames=abc``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from omegaconf import DictConfig, ListConfig, OmegaConf
from omegaconf.errors import ConfigKeyError, OmegaConfBaseException


class ConfigError(ValueError):
    """A config could not be loaded: what was wrong and what is allowed."""


def _compose(path: Path, overrides: Sequence[str] = (), schema_path: Path | None = None) -> DictConfig:
    """Hydra's composition of ``path`` (:func:`imap.conf_compose.compose`), its errors as ConfigError."""
    from imap.conf_compose import ComposeError, compose

    try:
        return compose(path, overrides)
    except ComposeError as err:
        if err.key is None or schema_path is None:
            raise ConfigError(str(err)) from None
        err_key = err.key
    # Hydra refused to set a key that is not in the config (without a leading +): name the valid ones
    base = _compose(schema_path) if schema_path.is_file() else _compose(path)
    where = "the command line" if err_key in _override_keys(overrides) else path
    raise ConfigError(_unknown(err_key, base, where))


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
    """Compose ``path`` with Hydra (its defaults, then ``overrides``), check it against the schema,
    resolve interpolations.

    Args:
        path: the YAML file.
        overrides: Hydra overrides (``key=value``, ``group=option``, ``+``/``++``/``~`` forms).
        schema: the file whose keys are the valid ones (default: ``base.yaml`` beside ``path``,
            if it exists).

    Raises:
        ConfigError: for a missing file, a malformed override, an unknown key or group option, or
            a wrong type — one line each.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    overrides = list(overrides)
    bad = [o for o in overrides if "=" not in o and not o.startswith("~")]
    if bad:
        raise ConfigError(f"overrides must look like key=value (or ~key), got {bad}")
    schema_path = Path(schema) if schema is not None else path.parent / "base.yaml"
    on_line = _override_keys(overrides)
    cfg = _compose(path, overrides, schema_path)
    base = _compose(schema_path) if schema_path.is_file() else OmegaConf.create(OmegaConf.to_container(cfg))
    OmegaConf.set_struct(base, True)
    try:
        merged = OmegaConf.merge(base, cfg)
    except OmegaConfBaseException as err:
        key = getattr(err, "full_key", None)
        where = "the command line" if key in on_line else path
        raise ConfigError(_explain(err, base, where)) from None
    try:
        OmegaConf.resolve(merged)
    except OmegaConfBaseException as err:
        raise ConfigError(_explain(err, base, path)) from None
    _check_types(merged, base)
    return merged


def _override_keys(overrides: Sequence[str]) -> set[str]:
    """The config keys (or groups) that ``overrides`` set, without ``+``/``++``/``~``."""
    return {o.lstrip("+~").split("=", 1)[0].split("@", 1)[0] for o in overrides}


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


def _unknown(key, base: DictConfig, where) -> str:
    valid = _valid_keys(base)
    parent = str(key).rsplit(".", 1)[0] if key and "." in str(key) else ""
    near = [v for v in valid if parent and v.startswith(parent + ".")] or valid
    return f"unknown config key {key!r} in {where}. Valid keys: {', '.join(near)}"


def _explain(err: OmegaConfBaseException, base: DictConfig, where) -> str:
    key = getattr(err, "full_key", None) or getattr(err, "key", None)
    if isinstance(err, ConfigKeyError) or "not in struct" in str(err):
        return _unknown(key, base, where)
    msg = str(err).splitlines()[0]
    return f"invalid config value for {key!r} in {where}: {msg}"


def to_container(cfg: DictConfig) -> dict:
    """A plain, resolved dict of ``cfg``."""
    return OmegaConf.to_container(cfg, resolve=True)
