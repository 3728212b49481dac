"""Checkpoints: the one place imap writes and reads them.

* **Writing** (:func:`save_checkpoint`): ``torch.save`` to ``<name>.tmp``, fsync, then rename over
  ``<name>``, so a crash never leaves half a file; with ``keep_previous`` the file it replaces is kept
  as ``<stem>.prev.pt`` (a hard link, so ``<name>`` exists at every moment). A full disk, a
  read-only directory or any other write failure is a one-line :class:`CheckpointError`, and the
  previous file is left as it was.
* **Reading** (:func:`load_checkpoint`): always ``torch.load(..., weights_only=True)``: a checkpoint
  holds only tensors and plain data (dicts, lists, str, int, float, the config as a plain dict), so
  loading one never runs code from the file. A truncated, corrupt or foreign file is a one-line
  :class:`CheckpointError`. Training checkpoints written before this format stored the numpy RNG
  state as a ``uint32`` array; that one array type (and no other numpy type) is also accepted.
* **Policies** (:func:`load_policy`): a shipped policy name, a checkpoint file or a training run
  directory → the network with its weights and the config it was trained with. ``imap-eval``,
  ``imap-replay --checkpoint`` and ``python -m imap.rl.export`` all load through it.

Examples:
    >>> from imap.rl.checkpoint import load_policy                                 # doctest: +SKIP
    >>> modules, cfg = load_policy("nav")       # imap/checkpoints/nav.pt         # doctest: +SKIP
    >>> cfg.env.interaction                                                        # doctest: +SKIP
    False
"""

from __future__ import annotations

import errno
import os
import pickle
import random
import shutil
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch

from imap.rl.checkpoint_files import CHECKPOINT_DIR, checkpoint_file, shipped_checkpoints  # noqa: F401 (re-exported)
"""Where the policies shipped with imap live (``imap/checkpoints/<name>.pt``)."""


class CheckpointError(ValueError):
    """A checkpoint could not be written or read: one line saying which file, what went wrong and
    what to do."""


# --------------------------------------------------------------------------- paths
def previous_path(path: str | Path) -> Path:
    """Where :func:`save_checkpoint` keeps the file it replaced: ``latest.pt`` → ``latest.prev.pt``."""
    path = Path(path)
    return path.with_name(f"{path.stem}.prev{path.suffix}")


# --------------------------------------------------------------------------- writing
def save_checkpoint(obj: dict, path: str | Path, keep_previous: bool = False) -> None:
    """Write ``obj`` to ``path`` atomically (temporary file, fsync, rename).

    Args:
        obj: tensors and plain data only (what ``weights_only=True`` loads).
        path: the checkpoint file.
        keep_previous: keep the file being replaced as :func:`previous_path` (``latest.prev.pt``).

    Raises:
        CheckpointError: the write failed (disk full, read-only or missing directory, ...); ``path``
            and its previous version are unchanged.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        if keep_previous and path.is_file():
            prev = previous_path(path)
            prev_tmp = prev.with_name(prev.name + ".tmp")
            prev_tmp.unlink(missing_ok=True)
            try:  # a second name for the current file: ``path`` never disappears, even for a moment
                os.link(path, prev_tmp)
            except OSError:  # a filesystem without hard links
                shutil.copyfile(path, prev_tmp)
            os.replace(prev_tmp, prev)
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    except (OSError, RuntimeError) as err:  # RuntimeError: torch's zip writer ("enforce fail ... file write failed")
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        raise CheckpointError(_write_error(path, err)) from None


def _fsync_dir(d: Path) -> None:
    """Make the renames durable (a no-op where directories cannot be opened)."""
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _write_error(path: Path, err: BaseException) -> str:
    code = getattr(err, "errno", None)
    free = None
    try:
        free = shutil.disk_usage(next(p for p in (path.parent, *path.parents) if p.exists())).free
    except (OSError, StopIteration):
        pass
    keep = f"{path.name} is unchanged" if path.exists() else "nothing was written"
    if code == errno.ENOSPC or (code is None and free is not None and free < 64 * 2**20):
        return f"cannot write checkpoint {path}: no space left on device; free some space and run again ({keep})"
    if code in (errno.EROFS, errno.EACCES, errno.EPERM):
        return (f"cannot write checkpoint {path}: {os.strerror(code).lower()}; the directory must be writable "
                f"({keep})")
    text = str(err).strip()
    reason = os.strerror(code) if code else text.splitlines()[0] if text else type(err).__name__
    return f"cannot write checkpoint {path}: {reason} ({keep})"


# --------------------------------------------------------------------------- reading
def _legacy_numpy_globals() -> list:
    """What a pre-weights_only training checkpoint needs: its numpy RNG state is one uint32 array
    (``np.random.get_state()``). Only that dtype is allowed: an object array is still refused."""
    try:
        from numpy._core.multiarray import _reconstruct
    except ImportError:  # numpy 1.x
        from numpy.core.multiarray import _reconstruct
    uint32 = type(np.dtype(np.uint32))
    return [_reconstruct, (_reconstruct, "numpy.core.multiarray._reconstruct"), np.ndarray, np.dtype, uint32]


@contextmanager
def _safe_globals():
    with torch.serialization.safe_globals(_legacy_numpy_globals()):
        yield


def load_checkpoint(path: str | Path, policy: bool = False) -> dict:
    """``torch.load(path, weights_only=True, map_location="cpu")`` with one-line errors.

    Args:
        path: the checkpoint file.
        policy: also require the ``modules`` and ``config`` entries of an imap policy (a training
            checkpoint or an exported policy).

    Raises:
        FileNotFoundError: no such file.
        CheckpointError: a directory, a truncated or corrupt file, a file that holds Python objects
            (which ``weights_only=True`` refuses to build), or (``policy``) not an imap policy.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no such checkpoint: {path}")
    if path.is_dir():
        raise CheckpointError(f"{path} is a directory, not a checkpoint file")
    try:
        with _safe_globals():
            obj = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        reason = _unpickler_reason(err)
        if reason is not None and not reason.startswith("Unsupported operand"):
            raise CheckpointError(f"{path} holds Python objects, not only tensors and plain data ({reason}); imap "
                                  "loads checkpoints with weights_only=True and never runs code from a file") from None
        raise CheckpointError(f"{path} is not a readable PyTorch checkpoint (truncated or corrupt: "
                              f"{reason or _first_line(err)})") from None
    except Exception as err:  # noqa: BLE001 - a foreign or damaged file can fail in any way inside torch.load
        raise CheckpointError(f"{path} is not a readable PyTorch checkpoint (truncated or corrupt: "
                              f"{_first_line(err)})") from None
    if policy and (not isinstance(obj, dict) or "modules" not in obj or "config" not in obj):
        raise CheckpointError(f"{path} is not an imap policy checkpoint (it needs 'modules' and 'config' entries)")
    return obj


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    if not text:
        return type(err).__name__
    return f"{type(err).__name__}: {text.splitlines()[0].split('. ')[0][:200]}"


def _unpickler_reason(err: BaseException) -> str | None:
    """The one informative line of torch's weights-only refusal (``None`` if it is not one)."""
    text = str(err)
    if not text.startswith("Weights only load failed"):
        return None
    for para in text.split("\n\n")[1:]:
        line = para.strip().replace("Please file an issue with the following so that we can make `weights_only=True` "
                                    "compatible with your use case: ", "")
        line = line.replace("WeightsUnpickler error:", "").strip()
        if line and not line.startswith("Check the documentation"):
            return line.splitlines()[0][:200]
    return "weights-only unpickler refused it"


# --------------------------------------------------------------------------- RNG state in a safe form
def rng_state() -> dict:
    """The global torch, numpy and Python RNG states as tensors and plain data."""
    name, mt, pos, has_gauss, cached = np.random.get_state()
    return {"torch": torch.get_rng_state(),
            "numpy": {"bit_generator": str(name), "key": torch.from_numpy(mt.astype(np.int64)), "pos": int(pos),
                      "has_gauss": int(has_gauss), "cached_gaussian": float(cached)},
            "python": random.getstate()}


def set_rng_state(state: dict) -> None:
    """Restore what :func:`rng_state` returned (or the ``torch_rng``/``numpy_rng`` entries of an
    older checkpoint, passed as ``{"torch": ..., "numpy": ...}``)."""
    if state.get("torch") is not None:
        torch.set_rng_state(state["torch"])
    np_state = state.get("numpy")
    if isinstance(np_state, dict):
        np.random.set_state((np_state["bit_generator"], np_state["key"].numpy().astype(np.uint32), np_state["pos"],
                             np_state["has_gauss"], np_state["cached_gaussian"]))
    elif np_state is not None:  # an older checkpoint: the tuple of np.random.get_state()
        np.random.set_state(tuple(np_state))
    if state.get("python") is not None:
        py = state["python"]
        random.setstate((py[0], tuple(py[1]), py[2]))


# --------------------------------------------------------------------------- policies
NETWORK_KEYS = ("model",)
"""Config sections that fix the network's parameters: a run resumes only with the same ones."""


def _flat(d, prefix: str = "") -> dict:
    out = {}
    for k, v in (d or {}).items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def config_changes(old: dict, new: dict) -> dict[str, tuple]:
    """``{dotted key: (old value, new value)}`` for every entry that differs (``resume`` aside)."""
    a, b = _flat(old), _flat(new)
    return {k: (a.get(k), b.get(k)) for k in sorted(set(a) | set(b))
            if k != "resume" and a.get(k) != b.get(k)}


def check_same_network(saved: dict, cfg: dict, where: str | Path) -> None:
    """Refuse to load the weights saved with config ``saved`` into a network built from ``cfg``.

    Raises:
        CheckpointError: naming each ``model.*`` entry that differs.
    """
    from imap.rl.migrate import migrate

    saved = migrate(saved)  # saved before model.memory existed: the network it had
    diff = {k: v for k, v in config_changes(saved, cfg).items() if k.split(".", 1)[0] in NETWORK_KEYS}
    if diff:
        what = ", ".join(f"{k}={new!r} (the checkpoint has {old!r})" for k, (old, new) in diff.items())
        raise CheckpointError(f"cannot resume {where} with a different network: {what}; model.* must stay as "
                              "trained (start a new run for another network)")


def load_state(modules, state: dict, where: str | Path) -> None:
    """``modules.load_state_dict(state)`` with a one-line error when the weights do not fit."""
    try:
        modules.load_state_dict(state)
    except (RuntimeError, KeyError) as err:
        raise CheckpointError(f"{where}: its weights do not fit the network of this config (env.camera, "
                              "env.interaction, env.open_close and model.* must stay as trained; "
                              f"{_first_line(err)})") from None


def policy_config(ckpt: dict) -> dict:
    """The config a checkpoint was trained with, as a plain dict in today's schema
    (:func:`imap.rl.migrate.migrate`): options added after it was trained get the values they had
    then, so an old policy acts in the world it learned in."""
    from imap.rl.migrate import migrate

    return migrate(ckpt["config"])


def load_policy(spec: str | Path):
    """The network and config of a policy: a shipped name (``nav``), a checkpoint file or a run directory.

    Returns:
        ``(modules, cfg)``: the :class:`~imap.models.policy.PolicyModules` with the saved weights
        and the config (a ``DictConfig``) they were trained with.

    Raises:
        FileNotFoundError: no such name, file or run directory.
        CheckpointError: an unreadable file, not an imap policy, or weights that do not fit.
    """
    from omegaconf import OmegaConf

    from imap.rl.modules import build_modules

    path = checkpoint_file(spec)
    ckpt = load_checkpoint(path, policy=True)
    cfg = OmegaConf.create(policy_config(ckpt))
    modules = build_modules(cfg)
    load_state(modules, ckpt["modules"], path)
    return modules, cfg
