"""YAML configs composed by Hydra on the schema of :mod:`imap.schema`.

A config file is a Hydra primary config: its ``defaults`` list names other configs of the same
directory (``base``, ``interact_nav``) and options of config groups (``reward: nav``,
``model: masked``, ``loss: vtrace``), merged in order, the file itself where ``_self_`` stands (by
default last). Command-line overrides use Hydra's grammar: ``train.frames=200000``, ``group=option``,
``+group=option`` (a group not in the defaults list), ``++key=value``, ``~key`` (back to the
schema's default), ``key=[a,b]``; a sweep (``seed=0,1``) needs ``-m`` (:mod:`imap.conf_compose`).

The schema is :class:`imap.schema.RunConfig` (``conf/base.yaml`` lists it first, so every config
that extends ``base`` is composed on it): an unknown key fails at once with the list of valid keys,
and a value of the wrong type with the expected type, both from OmegaConf as one line.

:func:`validate` is a separate step (the range checks the schema's fields name, and the checks
between fields: ``train.minibatch`` within a batch, ``env.num_envs`` divisible by
``env.num_workers``, a plain ``name``, a known ``device``). It reads only the final config, never how
it was composed, so it stays the same whichever loader builds the config.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any, Sequence

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import ConfigKeyError, OmegaConfBaseException

from imap.schema import CHECKS, DEVICES, SCHEMAS, checked_fields


def dataclass_options(cls, items, what: str, hint: str = "") -> dict:
    """``items`` (a mapping or ``None``) as keyword arguments of the dataclass ``cls``, checked: an
    unknown key is a one-line ``ValueError`` naming ``what`` (``"env"``, ``"mapping"``, ...) and the
    valid keys in field order, then ``hint``. The one dict → dataclass key check of imap
    (``tests/test_layers.py`` fails on another written by hand)."""
    import dataclasses

    items = dict(items or {})
    valid = [f.name for f in dataclasses.fields(cls)]
    bad = [k for k in items if k not in valid]
    if bad:
        name = f"option {bad[0]!r}" if len(bad) == 1 else f"options {sorted(bad)}"
        raise ValueError(f"unknown {what} {name}; valid: {', '.join(valid)}{hint}")
    return items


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


def _check_file(path: Path) -> None:
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        own = OmegaConf.load(path)
    except Exception as err:  # YAML syntax errors
        raise ConfigError(f"cannot parse {path}: {' '.join(str(err).split())}") from None
    if not isinstance(own, DictConfig):
        raise ConfigError(f"{path} must hold a mapping at the top level")
    if len(own) == 0:  # an empty file would silently train the schema's defaults under the name 'base'
        raise ConfigError(f"{path} is empty: a config needs at least 'defaults: [base]' and a 'name'")


def check_run_config(path: str | Path) -> None:
    """A config to train from names its run or extends one: it has ``defaults`` or ``name`` at the top
    level. A cut file ("# comment\\ndef") or some other YAML has neither and would otherwise compose
    into a config of one unknown key. (``imap-eval --config`` takes partial files: env/mapping only.)"""
    path = Path(path)
    _check_file(path)
    own = OmegaConf.load(path)
    if "defaults" not in own and "name" not in own:
        keys = ", ".join(map(str, list(own.keys())[:5]))
        raise ConfigError(f"{path} is not an imap training config (cut, or another file?): it has neither "
                          f"'defaults' nor 'name' at the top level, only {keys}")


def _valid_keys(cfg: DictConfig, prefix: str = "") -> list[str]:
    out = []
    for k, v in cfg.items_ex(resolve=False) if hasattr(cfg, "items_ex") else cfg.items():
        name = f"{prefix}{k}"
        if isinstance(v, DictConfig):
            out.extend(_valid_keys(v, name + "."))
        else:
            out.append(name)
    return out


def load_config(path: str | Path, overrides: Sequence[str] = (), schema: str | Path | None = None,
                check: bool = True) -> DictConfig:
    """Compose ``path`` with Hydra (its defaults, then ``overrides``), check it against the schema,
    resolve interpolations.

    Args:
        path: the YAML file.
        overrides: Hydra overrides (``key=value``, ``group=option``, ``+``/``++``/``~`` forms).
        schema: the file whose keys are the valid ones (default: ``base.yaml`` beside ``path``, or one
            directory up for a config in a sub-directory such as ``conf/clutter/``,
            if it exists).
        check: run :func:`validate` (ranges and consistency) on the result. ``imap-train`` turns
            it off only for the command line of a resume, whose values are checked once merged
            with the run's own config.

    Raises:
        ConfigError: for a missing or empty file, a malformed override, an unknown key or group
            option, a wrong type or (with ``check``) a value out of range — one line each.
    """
    path = Path(path)
    _check_file(path)
    overrides = list(overrides)
    bad = [o for o in overrides if "=" not in o and not o.startswith("~")]
    if bad:
        raise ConfigError(f"overrides must look like key=value (or ~key), got {bad}")
    empty = [o for o in overrides if "=" in o and not o.startswith("~") and not o.split("=", 1)[1].strip()]
    if empty:  # ``resume=$RUN`` with RUN unset must not quietly mean "no resume"
        raise ConfigError(f"override {empty[0]!r} has no value (an unset shell variable?); give a value, "
                          f"or {empty[0].split('=', 1)[0]}=null to set it to null")
    from imap.conf_compose import config_home

    schema_path = Path(schema) if schema is not None else config_home(path)[0] / "base.yaml"
    on_line = _override_keys(overrides)
    cfg = _compose(path, overrides, schema_path)
    base = _compose(schema_path) if schema_path.is_file() else OmegaConf.create(OmegaConf.to_container(cfg))
    OmegaConf.set_struct(base, True)
    try:  # as a plain container: a key Hydra added (``+new=1``) is then unknown to the schema's class
        merged = OmegaConf.merge(base, OmegaConf.create(OmegaConf.to_container(cfg)))
    except OmegaConfBaseException as err:
        key = getattr(err, "full_key", None)
        # the key itself, or (a new section: ``++foo.bar=1`` fails at ``foo``) a key under it, was set on the line
        on = key is not None and any(o == key or o.startswith(f"{key}.") for o in on_line)
        where = "the command line" if on else path
        raise ConfigError(_explain(err, base, where)) from None
    try:
        OmegaConf.resolve(merged)
    except OmegaConfBaseException as err:
        raise ConfigError(_explain(err, base, path)) from None
    if check:
        validate(merged)
    return merged


def _override_keys(overrides: Sequence[str]) -> set[str]:
    """The config keys (or groups) that ``overrides`` set, without ``+``/``++``/``~``."""
    return {o.lstrip("+~").split("=", 1)[0].split("@", 1)[0] for o in overrides}


# --------------------------------------------------------------------------- validation
_CHOICE_NOTES = {
    "model.arch": " (the original code's SB3 network, imap/models/policy.py)",
    "reward.voxel_key": " (the mapping transform's gains: objects and furniture parts, or movable objects only)",
}
_PLAIN_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.+-]*$")


def _get(cfg, key: str) -> tuple[bool, Any]:
    node = cfg
    for part in key.split("."):
        if not hasattr(node, "keys") or part not in node.keys():
            return False, None
        node = node[part]
    return True, node


def validate(cfg) -> None:
    """Range and consistency checks of a loaded config (a ``DictConfig`` or plain dict).

    Independent of how the config was composed: it reads only the final values. Keys the config
    does not have are skipped.

    Raises:
        ConfigError: one line naming the key, what it is and what is allowed.
    """
    _check_finite(cfg)

    def each(keys, ok, allowed):
        for key in keys:
            present, v = _get(cfg, key)
            if present and v is not None and not ok(v):
                raise ConfigError(f"config key {key} must be {allowed}, got {v!r}")

    for schema in SCHEMAS.values():  # the checks next to the fields; keys of another schema are absent
        for key, check, choices in checked_fields(schema):
            if check is not None:
                each((key,), CHECKS[check][0], CHECKS[check][1])
            if choices is not None:
                each((key,), lambda v, c=choices: v in c, f"one of {', '.join(choices)}" + _CHOICE_NOTES.get(key, ""))
    each(("device",), lambda v: v in DEVICES or str(v).startswith("cuda:"),
         f"one of {', '.join(DEVICES)} or cuda:N (the learner's device; collection stays on the CPU)")
    each(("name",), lambda v: bool(_PLAIN_NAME.match(str(v))) and str(v) not in (".", ".."),
         "a plain name (letters, digits, '_', '-', '.', '+'; no '/' or '..'): it names the run directory")
    each(("run_dir", "out"), lambda v: str(v).strip() != "", "a directory (not empty)")
    each(("resume",), lambda v: str(v).strip() != "",
         "a run directory or null: 'resume=' with no value (an unset shell variable?) would start a new run; "
         "leave resume out for a new run")
    conv = [_get(cfg, f"model.{k}") for k in ("channels", "kernels", "strides")]
    if all(p for p, _ in conv):
        lists = [list(v) for _, v in conv]
        if (len({len(x) for x in lists}) != 1 or not lists[0]
                or not all(isinstance(i, int) and not isinstance(i, bool) and i >= 1 for x in lists for i in x)):
            raise ConfigError("config keys model.channels, model.kernels and model.strides must be non-empty lists of "
                              f"positive integers of the same length, got {lists[0]}, {lists[1]}, {lists[2]}")
    (has_e, envs), (has_w, workers) = _get(cfg, "env.num_envs"), _get(cfg, "env.num_workers")
    if has_e and has_w and envs % workers:
        raise ConfigError(f"config key env.num_envs ({envs}) must be a multiple of env.num_workers ({workers}): "
                          "each worker process steps the same number of envs")
    (has_s, steps), (has_m, mb) = _get(cfg, "train.steps_per_env"), _get(cfg, "train.minibatch")
    if has_e and has_s and has_m and mb > envs * steps:
        raise ConfigError(f"config key train.minibatch ({mb}) must be at most the frames of one batch, env.num_envs x "
                          f"train.steps_per_env = {envs} x {steps} = {envs * steps}: a larger minibatch never fills, "
                          "so no update would run")
    (has_mem, memory), (has_q, seq) = _get(cfg, "model.memory"), _get(cfg, "train.sequence")
    if has_mem and memory != "none" and has_q and has_s and has_m:
        if steps % seq or mb % seq:
            raise ConfigError(f"config key train.sequence ({seq}) must divide train.steps_per_env ({steps}) and "
                              f"train.minibatch ({mb}): model.memory={memory} trains on whole sequences of "
                              "train.sequence steps, cut from each env's rollout and drawn whole into minibatches")


def _check_finite(cfg, prefix: str = "") -> None:
    for key in cfg.keys():
        v = cfg[key]
        if hasattr(v, "keys"):
            _check_finite(v, f"{prefix}{key}.")
        elif isinstance(v, float) and not math.isfinite(v):
            raise ConfigError(f"config key {prefix}{key} must be a finite number, got {v!r}")


def _unknown(key, base: DictConfig, where) -> str:
    valid = _valid_keys(base)
    parent = str(key).rsplit(".", 1)[0] if key and "." in str(key) else ""
    near = [v for v in valid if parent and v.startswith(parent + ".")] or valid
    return f"unknown config key {key!r} in {where}. Valid keys: {', '.join(near)}"


def _explain(err: OmegaConfBaseException, base: DictConfig, where) -> str:
    key = getattr(err, "full_key", None) or getattr(err, "key", None)
    if isinstance(err, ConfigKeyError) or "not in struct" in str(err):
        return _unknown(key, base, where)
    from imap.conf_compose import type_error

    typed = type_error(err)
    if typed is not None:
        return f"{typed} (in {where})" if where != "the command line" else typed
    msg = str(err).splitlines()[0]
    return f"invalid config value for {key!r} in {where}: {msg}"


def to_container(cfg: DictConfig) -> dict:
    """A plain, resolved dict of ``cfg``."""
    return OmegaConf.to_container(cfg, resolve=True)
