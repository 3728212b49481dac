"""Config composition and multirun sweeps with Hydra (``hydra-core``), for :mod:`imap.config`.

A config file is a Hydra primary config: its ``defaults`` list names other configs of its directory
(``base``, ``interact_nav``) and options of config groups (``reward: nav``, ``model: masked``,
``loss: vtrace``: the sub-directories of ``conf/``); command-line overrides use Hydra's grammar
(``key=value``, ``+key=value``, ``++key=value``, ``~key``, ``group=option``, ``key=[a,b]``). Hydra
composes on the schema (:mod:`imap.schema`'s dataclasses, stored in its ``ConfigStore`` as
``imap_schema`` and ``scanbot_global_schema``, which ``conf/base.yaml`` and
``conf/scanbot_global.yaml`` list first), so OmegaConf checks every key and type as it merges; a
wrong type is one line (:func:`type_error`). ``~key`` of a schema field sets it back to the
schema's default (a structured config has no key to delete).

:func:`multirun` runs a sweep (``seed=0,1,2 train.lr=1e-3,1e-4``) as a Hydra multirun: the basic
launcher runs the jobs one after another in this process; ``hydra/launcher=submitit_slurm`` (the
``dist`` extra) sends them to Slurm. Every Hydra error is turned into one line (:class:`ComposeError`).
"""

from __future__ import annotations

import contextlib
import sys
import time
from pathlib import Path
from typing import Callable, Iterator, Sequence

from omegaconf import DictConfig

VERSION_BASE = "1.3"  # Hydra 1.3 defaults: no chdir into the job directory


class ComposeError(ValueError):
    """Hydra could not compose a config; ``key`` is the unknown config key when that was the cause."""

    def __init__(self, message: str, key: str | None = None):
        super().__init__(message)
        self.key = key


def _one_line(text: str) -> str:
    """Hydra's multi-line messages as one line (without the link to its grammar docs)."""
    lines = [ln.strip() for ln in str(text).splitlines()]
    lines = [ln for ln in lines if ln and not ln.startswith("See https://hydra.cc")]
    return " ".join(ln if ln.endswith((".", ":", ";")) or ln is lines[-1] else ln + ";" for ln in lines)


_TYPE_NAMES = {int: "an integer", float: "a number", bool: "true/false", str: "a string"}
_OMEGACONF_TYPES = {"Integer": int, "Float": float, "Boolean": bool, "String": str}


def _type_name(hint) -> str:
    import dataclasses
    import typing

    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if type(None) in typing.get_args(hint) and len(args) == 1:  # Optional[X]
        return f"{_type_name(args[0])} or null"
    if typing.get_origin(hint) is list:
        return f"a list of {_type_name(args[0]).split(' ', 1)[-1]}s" if args else "a list"
    if dataclasses.is_dataclass(hint):
        return "a mapping"
    return _TYPE_NAMES.get(hint, getattr(hint, "__name__", str(hint)))


def type_error(err: Exception) -> str | None:
    """OmegaConf's ``ValidationError`` (a value that is not of its schema field's type) as imap's one
    line, ``config key train.frames must be an integer, got 'abc'``; ``None`` for another error."""
    import dataclasses
    import re
    import typing

    from omegaconf.errors import ValidationError

    if not isinstance(err, ValidationError) or not getattr(err, "full_key", None):
        return None
    owner, value = getattr(err, "object_type", None), getattr(err, "value", None)
    got = "null" if value is None else repr(value)
    want = None
    if dataclasses.is_dataclass(owner):
        want = _type_name(typing.get_type_hints(owner).get(str(err.key)))
    else:  # an element of a list: the message names the element type
        found = re.search(r"converted to (\w+)", str(getattr(err, "msg", err)))
        want = _TYPE_NAMES.get(_OMEGACONF_TYPES.get(found.group(1))) if found else None
    if want is None:
        return f"invalid config value for {err.full_key!r}: {str(getattr(err, 'msg', err)).splitlines()[0]}"
    return f"config key {err.full_key} must be {want}, got {got}"


def _explain(err: Exception, where: str) -> ComposeError:
    from hydra.errors import MissingConfigException, OverrideParseException
    from omegaconf.errors import ConfigAttributeError, ConfigKeyError

    chain, cause = [], err.__cause__ or err.__context__
    while cause is not None and len(chain) < 8:  # Hydra wraps OmegaConf's error once or twice
        chain.append(cause)
        cause = cause.__cause__ or cause.__context__
    for cause in chain:
        if isinstance(cause, (ConfigAttributeError, ConfigKeyError)) and getattr(cause, "full_key", None):
            return ComposeError(f"unknown config key {cause.full_key!r}", key=str(cause.full_key))
        typed = type_error(cause)
        if typed is not None:
            return ComposeError(typed)
    if isinstance(err, MissingConfigException) and err.missing_cfg_file:
        what = err.missing_cfg_file
        group = what.rsplit("/", 1)[0] if "/" in what else None
        opts = f"; options of {group!r}: {', '.join(err.options)}" if group and err.options else ""
        return ComposeError(f"no config {what!r} (in {where}){opts}")
    msg = _one_line(err)
    if isinstance(err, OverrideParseException):
        return ComposeError(f"cannot parse the override in {where}: {msg} (overrides look like key=value, "
                            f"+key=value, ++key=value, ~key or group=option)")
    if msg.startswith("Ambiguous value for argument"):
        arg = msg.split("'", 2)[1] if msg.count("'") >= 2 else msg
        return ComposeError(f"{arg!r} is a sweep: for a list write key=[a,b], for a string with a comma "
                            f"key='a,b', or run a sweep with -m/--multirun")
    return ComposeError(f"{msg} (in {where})")


def _store_schemas() -> None:
    """:data:`imap.schema.SCHEMAS` in Hydra's ConfigStore, where ``defaults: [imap_schema]`` finds them."""
    from hydra.core.config_store import ConfigStore

    from imap.schema import SCHEMAS

    store = ConfigStore.instance()
    for name, cls in SCHEMAS.items():
        store.store(name=name, node=cls)


def _back_to_defaults(path: Path, overrides: list[str]) -> list[str]:
    """``~key`` of a field of the schema as ``key=<its default>`` (``~reward.beta``: back to 0.2): a
    structured config refuses to delete a field. ``~group`` (a defaults-list entry) and ``~key=value``
    stay Hydra's."""
    import dataclasses

    from omegaconf import OmegaConf

    wanted = [o for o in overrides if o.startswith("~") and "=" not in o]
    if not wanted:
        return overrides
    home, name = _primary(path)
    with _hydra_at(home):  # the schema is the primary config's (no override changes it)
        from hydra import compose as hydra_compose

        typ = OmegaConf.get_type(hydra_compose(config_name=name))
    if not dataclasses.is_dataclass(typ):
        return overrides
    defaults = OmegaConf.structured(typ)
    out = []
    for o in overrides:
        key = o[1:]
        node = OmegaConf.select(defaults, key, default="<absent>") if o in wanted else "<absent>"
        if node == "<absent>" or ("." not in key and (home / key).is_dir()):
            out.append(o)  # not a field (or a group): Hydra's deletion
            continue
        flat = OmegaConf.to_container(node) if OmegaConf.is_config(node) else node
        out.extend(f"{key}{k}={_value(v)}" for k, v in _leaves(flat))
    return out


def group_overrides_as_keys(path: str | Path, overrides: Sequence[str]) -> list[str]:
    """``overrides`` with each group override (``+model=gru``, ``reward=voxel``: a sub-directory of
    ``path``'s config directory) replaced by the ``key=value`` overrides of what it changes in
    ``path`` — for a config that has no defaults list, a run's saved ``config.yaml`` on resume, where
    Hydra cannot append a group (``Could not append to config. An item is already at 'model'``).
    Key overrides are kept as they are, after those of the groups."""
    from omegaconf import OmegaConf

    path = Path(path)
    home = _primary(path)[0]
    groups = [o for o in overrides if "=" in o and "." not in o.split("=", 1)[0]
              and (home / o.split("=", 1)[0].lstrip("+~").split("@", 1)[0]).is_dir()]
    if not groups:
        return list(overrides)
    before = OmegaConf.to_container(compose(path), resolve=False)
    after = OmegaConf.to_container(compose(path, groups), resolve=False)
    changed = [f"{key[1:]}={_value(v)}" for key, v in _leaves(after)
               if _get_leaf(before, key[1:]) != (v,)]
    return changed + [o for o in overrides if o not in groups]


def _get_leaf(tree: dict, dotted: str):
    """``(value,)`` at ``dotted`` in ``tree``, ``()`` if absent."""
    node = tree
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            return ()
        node = node[part]
    return (node,)


def _leaves(value, prefix: str = ""):
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _leaves(v, f"{prefix}.{k}")
    else:
        yield prefix, value


def _value(v) -> str:
    """A default as a value of Hydra's override grammar."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, list):
        return "[" + ",".join(_value(x) for x in v) + "]"
    return _quote(str(v))


@contextlib.contextmanager
def _hydra_at(config_dir: Path) -> Iterator[None]:
    """Hydra initialised on ``config_dir``; works inside a running Hydra job too (a sweep job that
    loads another config, e.g. a run's saved ``config.yaml`` on resume), restoring that job's state."""
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    _store_schemas()
    gh = GlobalHydra.instance()
    outer = gh.hydra
    gh.clear()
    try:
        with initialize_config_dir(config_dir=str(config_dir.resolve()), version_base=VERSION_BASE):
            yield
    finally:
        GlobalHydra.instance().hydra = outer


def config_home(path: Path) -> tuple[Path, str]:
    """Hydra's config directory and config name of the file ``path``: its own directory, or — for a
    config in a sub-directory of a config directory (``conf/clutter/nav.yaml``: no ``base.yaml``
    beside it, one above) — the directory above, with ``clutter/nav`` as the name, so that its
    defaults list reaches the configs and groups there (``/nav``, ``/base``)."""
    path = Path(path)
    if not (path.parent / "base.yaml").is_file() and (path.parent.parent / "base.yaml").is_file():
        return path.parent.parent, f"{path.parent.name}/{path.stem}"
    return path.parent, path.stem


def _primary(path: Path) -> tuple[Path, str]:
    """:func:`config_home`, with a config of a sub-directory wrapped in a primary config of the top
    directory (a ConfigStore node whose defaults list is only that file): Hydra resolves a group
    override of the command line (``+model=gru``) relative to the primary config's directory, so
    ``conf/clutter/interact_nav.yaml +model=gru`` looked for ``clutter/model/gru``; through the
    wrapper it finds ``model/gru``, as for a config of the top directory."""
    home, name = config_home(path)
    if "/" not in name:
        return home, name
    from hydra.core.config_store import ConfigStore

    primary = "_imap_primary__" + name.replace("/", "__")
    ConfigStore.instance().store(name=primary, node={"defaults": [f"/{name}", "_self_"]})
    return home, primary


def _check_path(path: Path) -> None:
    if not path.is_file():
        raise ComposeError(f"config file not found: {path}")
    if path.suffix != ".yaml":
        raise ComposeError(f"config files end in .yaml (Hydra finds configs by name), got {path}")


def parse_overrides(overrides: Sequence[str]):
    """Hydra ``Override`` objects of ``overrides`` (a :class:`ComposeError` for a malformed one)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    try:
        return OverridesParser.create().parse_overrides(list(overrides))
    except HydraException as err:
        raise _explain(err, "the command line") from None


def compose(path: str | Path, overrides: Sequence[str] = ()) -> DictConfig:
    """``path`` composed by Hydra with its defaults list and ``overrides``: unresolved, in struct
    mode, without the ``hydra`` node.

    Raises:
        ComposeError: a missing file, a malformed override, an unknown group option, an unknown key
            without ``+`` (``key`` set), a sweep outside a multirun, ... — one line each.
    """
    from hydra import compose as hydra_compose
    from hydra.errors import HydraException

    path = Path(path)
    _check_path(path)
    try:
        overrides = _back_to_defaults(path, list(overrides))
        home, name = _primary(path)
        with _hydra_at(home):
            return hydra_compose(config_name=name, overrides=overrides)
    except HydraException as err:
        raise _explain(err, f"{path} or the command line") from None
    except RecursionError:
        raise ComposeError(f"cannot compose {path}: its defaults list includes itself, directly or through "
                           "another config it lists (a cycle); remove the entry that leads back to it") from None
    except Exception as err:  # YAML syntax errors and the like, raised while loading a file
        raise ComposeError(f"cannot compose {path}: {_one_line(err)}") from None


def sweep_jobs(path: str | Path, overrides: Sequence[str]) -> list[list[str]]:
    """The jobs of a sweep: one override list per combination (Hydra's basic sweeper expansion:
    ``seed=0,1 train.lr=1e-3,1e-4`` gives four), ``hydra.*`` overrides left out."""
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException
    # the basic sweeper's own expansion, so that the checked jobs are exactly the launched ones
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper

    path = Path(path)
    _check_path(path)
    try:
        with _hydra_at(config_home(path)[0]):  # the config loader resolves glob(...) sweeps over group options
            parser = OverridesParser.create(config_loader=GlobalHydra.instance().config_loader())
            parsed = [o for o in parser.parse_overrides(list(overrides)) if not o.is_hydra_override()]
            batches = BasicSweeper.split_arguments(parsed, None)
    except HydraException as err:
        raise _explain(err, "the command line") from None
    return [list(job) for job in batches[0]]


@contextlib.contextmanager
def _argv(argv: list[str]) -> Iterator[None]:
    saved = sys.argv
    sys.argv = argv
    try:
        yield
    finally:
        sys.argv = saved


def multirun(path: str | Path, overrides: Sequence[str], task: Callable[[list[str]], object],
             sweep_dir: str | Path | None = None, prog: str = "imap") -> Path:
    """Run the sweep ``overrides`` over ``path`` as a Hydra multirun; ``task(job_overrides)`` runs
    one job (it gets the job's overrides, ``hydra.*`` left out, and composes them itself).

    Hydra's sweep directory (``multirun.yaml``, one ``<job number>/.hydra/`` per job) goes to
    ``sweep_dir`` unless an override sets ``hydra.sweep.dir``; the launcher is Hydra's basic one
    unless ``hydra/launcher=...`` says otherwise. Returns the sweep directory.
    """
    import hydra
    from hydra.core.hydra_config import HydraConfig

    path = Path(path).resolve()
    _check_path(path)
    overrides = _back_to_defaults(path, list(overrides))
    if sweep_dir is None:
        sweep_dir = Path("multirun") / f"{path.stem}__{time.strftime('%Y%m%d-%H%M%S')}"
    if not any(o.lstrip("+").startswith("hydra.sweep.dir=") for o in overrides):
        overrides.append(f"hydra.sweep.dir={_quote(str(Path(sweep_dir).resolve()))}")
    if not any(o.lstrip("+").startswith("hydra.job.name=") for o in overrides):
        overrides.append(f"hydra.job.name={_quote(prog)}")  # names each job's log file, <job>/<prog>.log

    def job(_cfg: DictConfig):  # Hydra's composition of this job: ``task`` composes again, with the schema
        return task(list(HydraConfig.get().overrides.task))

    job.__module__ = getattr(task, "__module__", __name__)
    app = hydra.main(config_path=None, config_name=None, version_base=VERSION_BASE)(job)
    home, name = _primary(path)
    argv = [prog, "--config-path", str(home), "--config-name", name, "--multirun", *overrides]
    with _argv(argv):
        app()
    found = [o.split("=", 1)[1] for o in overrides if o.lstrip("+").startswith("hydra.sweep.dir=")]
    return Path(found[-1].strip("'\""))


def _quote(value: str) -> str:
    """``value`` as a quoted Hydra string (paths may hold characters of the override grammar)."""
    return "'" + value.replace("\\", "\\\\").replace("'", "\\'") + "'"
