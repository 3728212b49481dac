"""What the commands that train a per-pixel network on collected frames share
(:mod:`imap.rl.affordance`, :mod:`imap.rl.segmentation`): shards of samples written whole, an
explorer's collection loop that resumes after the last shard, a resumable epoch loop, and the command
line's one-line errors and signals.

Kept by hand rather than in a data/trainer library: the shards are a few ``.npz`` files that must be
readable with numpy alone and survive a kill (temporary name, then rename), and the epoch loop is
twenty lines whose state (model, optimiser, generator, epoch) is saved whole after every epoch, which
is what makes ``train`` resume exactly.
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from imap import faults, keys


# --------------------------------------------------------------------------- shards
def shards(directory: Path) -> list[Path]:
    """The whole shards of ``directory`` in order (``shard_00000.npz`` ...)."""
    return sorted(Path(directory).glob("shard_*.npz"))


def read_shard(path: Path, what: str, only: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
    """The arrays of one shard (``only`` those named: an npz decompresses each array on access); a cut
    or foreign file is a one-line ``ValueError`` that says what to do."""
    try:
        with np.load(path) as z:
            return {k: z[k] for k in (z.files if only is None else only)}
    except Exception as err:
        raise ValueError(f"{path} is not a readable {what} shard ({type(err).__name__}): delete it and run "
                         "collect again (it continues after the last whole shard)") from None


def write_shard(out: Path, arrays: dict[str, np.ndarray]) -> Path:
    """The next shard of ``out``, written to a temporary name and renamed: a kill leaves whole shards only."""
    k = len(shards(out))
    path, tmp = out / f"shard_{k:05d}.npz", out / f".shard_{k:05d}.tmp.npz"
    try:
        np.savez_compressed(tmp, **arrays)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)  # interrupted while compressing: no half file left behind
    return path


def _nearest_existing(path: Path) -> Path:
    """``path`` or its nearest ancestor that exists (where a destination would be created)."""
    while not path.exists():
        path = path.parent
    return path


def check_out_dir(out: Path) -> None:
    """A directory destination, checked before any work: not a file, its nearest existing parent writable."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a directory")
    parent = _nearest_existing(out)
    if not os.access(parent, os.W_OK):
        raise ValueError(f"--out {out}: {parent} is not writable")


def check_file_out(out: Path, example: str, option: str = "--out") -> None:
    """A file destination, checked before any work: not a directory, its nearest existing parent a
    writable directory."""
    if out.is_dir():
        raise ValueError(f"{option} {out} is a directory: give a file's path (e.g. {example})")
    parent = _nearest_existing(out.parent)
    if not parent.is_dir() or not os.access(parent, os.W_OK):
        raise ValueError(f"{option} {out}: {parent} is not a writable directory")


# --------------------------------------------------------------------------- collection
def collect_frames(out: Path, env, explorer, samples: int, done: int, shard: int, record: Callable,
                   pack: Callable[[dict], dict], desc: str, progress: bool = True) -> Path:
    """Step ``env`` with ``explorer`` (``act(held) -> actions``, ``reset(i)``), ended episodes
    starting again, and call ``record(t, td, next, action, buf)`` after every step; each time ``buf``
    (a dict of lists, its first list the sample count) holds ``shard`` samples, ``pack(buf)`` is written as
    the next shard, until ``samples`` are there (``done`` of them before this call). Closes ``env``."""
    from tqdm.auto import tqdm

    buf: dict[str, list] = {}
    bar = tqdm(total=samples, initial=done, desc=desc, unit="sample", disable=not progress)
    try:
        td = env.reset()
        t = 0
        while done < samples:
            held = td.get(keys.HELD_OBJECT).reshape(-1).numpy() > 0
            action = explorer.act(held)
            td.set(keys.ACTION, torch.from_numpy(action))
            stepped, root = env.step_and_maybe_reset(td)  # ended episodes start again
            nxt = stepped.get("next")
            record(t, td, nxt, action, buf)
            while buf and len(next(iter(buf.values()))) >= shard and done < samples:
                write_shard(out, pack({k: v[:shard] for k, v in buf.items()}))
                for v in buf.values():
                    del v[:shard]
                done += shard
                bar.update(shard)
            for i in np.flatnonzero(nxt.get(keys.DONE).reshape(-1).numpy()):
                explorer.reset(int(i))
            td = root
            t += 1
    finally:
        bar.close()
        env.close()
    return out


# --------------------------------------------------------------------------- training
def fit(model: torch.nn.Module, n_train: int, batch_loss: Callable, state_path: Path, signature: dict,
        epochs: int, batch: int, lr: float, gen: torch.Generator, desc: str, prog: str,
        progress: bool = True) -> None:
    """Adam with a cosine decay over ``epochs``; each epoch a permutation of ``range(n_train)`` (from
    ``gen``) in batches of ``batch`` indices, ``batch_loss(idx, flip)`` giving the loss (``flip``: a
    left-right flip drawn from ``gen``). The state (model, optimiser, generator, epoch and
    ``signature``) is saved whole to ``state_path`` after every epoch and resumed from there when its
    signature matches (other data or settings: it starts again)."""
    from tqdm.auto import tqdm

    opt = torch.optim.Adam(model.parameters(), lr=lr)
    start = 0
    if state_path.is_file():
        try:
            st = torch.load(state_path, weights_only=True)  # tensors and plain data only: no code runs
        except Exception as err:
            raise ValueError(f"{state_path} is not a readable training state ({type(err).__name__}): delete it to "
                             "start the training again") from None
        if isinstance(st, dict) and all(st.get(k) == v for k, v in signature.items()):
            model.load_state_dict(st["model"])
            opt.load_state_dict(st["opt"])
            gen.set_state(st["gen"])
            start = int(st["epoch"])
            print(f"{prog}: resuming {state_path} after epoch {start}")
    steps = math.ceil(n_train / batch)
    bar = tqdm(total=epochs * steps, initial=start * steps, desc=desc, unit="batch", disable=not progress)
    try:
        for epoch in range(start, epochs):
            model.train()
            for g in opt.param_groups:  # cosine decay over the epochs
                g["lr"] = lr * 0.5 * (1 + math.cos(math.pi * epoch / epochs))
            order = torch.randperm(n_train, generator=gen)
            for b in range(steps):
                flip = bool(torch.rand((), generator=gen) < 0.5)
                loss = batch_loss(order[b * batch:(b + 1) * batch], flip)
                opt.zero_grad()
                loss.backward()
                opt.step()
                bar.update(1)
                bar.set_postfix(loss=f"{float(loss.detach()):.3f}")
            tmp = state_path.with_name(f".{state_path.name}.tmp")
            torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "gen": gen.get_state(),
                        "epoch": epoch + 1, **signature}, tmp)
            os.replace(tmp, state_path)  # a kill while saving leaves the previous epoch's state whole
            faults.point("pixelnet.epoch")
    finally:
        bar.close()
    model.eval()


@torch.no_grad()
def predict(model, rgb: torch.Tensor, depth: torch.Tensor, batch: int = 256) -> torch.Tensor:
    """Sigmoid probabilities (N, C, H, W) of a U-Net on uint8 rgb and metre depth."""
    from imap.models.unet import network_input

    out = [torch.sigmoid(model(network_input(rgb[i:i + batch], depth[i:i + batch].to(torch.float32))))
           for i in range(0, len(rgb), batch)]
    return torch.cat(out) if out else torch.empty(0)


def best_f1_threshold(scores: np.ndarray, labels: np.ndarray) -> float:
    """The score threshold of the best F1 (0.5 when there is no positive)."""
    if labels.sum() == 0 or len(scores) == 0:
        return 0.5
    order = np.argsort(-scores)
    s, y = scores[order], labels[order]
    tp = np.cumsum(y)
    precision, recall = tp / np.arange(1, len(y) + 1), tp / y.sum()
    f1 = 2 * precision * recall / np.maximum(precision + recall, 1e-12)
    return float(s[int(np.argmax(f1))])


def average_precision(scores: np.ndarray, labels: np.ndarray) -> float:
    """Non-interpolated AP (the mean precision at each positive, ranked by score; NaN without positives)."""
    labels = np.asarray(labels, bool)
    if labels.sum() == 0:
        return float("nan")
    order = np.argsort(-np.asarray(scores), kind="stable")
    y = labels[order]
    tp = np.cumsum(y)
    return float((tp[y] / (np.flatnonzero(y) + 1)).mean())


# --------------------------------------------------------------------------- command line
def parser(module: str, doc: str, what: str, samples: int, epochs: int, helps: tuple[str, str, str]):
    """The three sub-commands (collect, train, evaluate) with the options both commands share;
    returns ``(parser, collect, train, evaluate)`` for each command's own options."""
    import argparse

    name = module.rsplit(".", 1)[-1]
    p = argparse.ArgumentParser(prog=f"python -m {module}", description=doc.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("collect", help=helps[0])
    c.add_argument("--out", type=Path, default=Path(f"runs/{name}/data"))
    c.add_argument("--scenes", default="train")
    c.add_argument("--samples", type=int, default=samples)
    c.add_argument("--envs", type=int, default=4)
    c.add_argument("--seed", type=int, default=0)
    t = sub.add_parser("train", help=helps[1])
    t.add_argument("--data", type=Path, default=Path(f"runs/{name}/data"))
    t.add_argument("--out", type=Path, default=Path(f"runs/{name}/{name}_unet.pt"))
    t.add_argument("--epochs", type=int, default=epochs)
    t.add_argument("--seed", type=int, default=0)
    e = sub.add_parser("evaluate", help=helps[2])
    e.add_argument("--model", type=Path, required=True)
    e.add_argument("--data", type=Path, required=True, help=f"{what} collected on the kitchens to measure on")
    e.add_argument("--json", type=Path, default=None, help="also write the figures there")
    for s in (c, t, e):
        s.add_argument("--no-progress", action="store_true", help="no progress bar (evaluate shows none)")
    return p, c, t, e


def check_counts(args) -> None:
    """The sub-commands' numbers, checked before any work."""
    if args.cmd == "collect" and (args.samples < 1 or args.envs < 1):
        raise ValueError("--samples and --envs must be >= 1")
    if args.cmd == "train" and args.epochs < 1:
        raise ValueError(f"--epochs must be >= 1, got {args.epochs}")
    if args.cmd == "evaluate" and args.json is not None:
        check_file_out(args.json, "figures.json", "--json")


def evaluate_to_json(args, evaluate: Callable) -> dict:
    """``evaluate(model, data)``, its figures also written to ``--json`` when given."""
    import json

    res = evaluate(args.model, args.data)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=2))
    return res


def run_command(prog: str, body: Callable[[], None]) -> int:
    """Run a command's ``body``: a ``ValueError`` is one line ``prog: ...`` (exit 1), SIGINT/SIGTERM at any
    phase one line and exit 130/143 (:mod:`imap.signals`); what is already written stays whole
    (shards and training states are written under temporary names and renamed)."""
    from imap import signals

    saved = signals.install()
    try:
        faults.point("cli.start")
        body()
    except KeyboardInterrupt as err:
        signals.exit_interrupted(prog, signals.signum_of(err),
                                 "whole shards and the last epoch's state are kept: run the same command to go on")
    except ValueError as err:
        raise SystemExit(f"{prog}: {err}") from None
    finally:
        signals.restore(saved)
    return 0


def command_line(prog: str) -> str:
    return " ".join([prog, *sys.argv[1:]])
