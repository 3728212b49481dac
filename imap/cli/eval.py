"""``imap-eval PROTOCOL [options]``: compare exploration policies on the paper's protocols.

Protocols (defaults are the paper's budgets):
    coverage   OC and PC per step: 5 evaluation scenes x 10 episodes x 1024 steps (Figure 4)
    voxels     observed voxels / completeness of the objects: eval scenes x 2 episodes x 400 steps,
               every episode's map as a Rerun recording (Figures 5 and 6)
    occlusion  hidden objects behind occluders on a shelf (occlusion_shelf), 5 episodes x 400 steps (Figure 7)
    ceiling    no policy: how much of every object any agent could see by looking alone, and with
               interaction (the visibility ceiling), eval scenes x 5 episodes (docs/evaluation.md)

Policies: random, frontier (scripted explorer with greedy take/put), a shipped checkpoint name
(imap/checkpoints/*.pt: interact_nav, nav, interact, ...), a checkpoint file or a training run directory.

Examples:
    imap-eval coverage
    imap-eval coverage --policies random frontier interact_nav --episodes 2 --steps 400 --workers 2
    imap-eval voxels --policies interact_nav nav --categories Apple Mug Bowl
    imap-eval occlusion --policies frontier nav runs/interact_nav__0__20261213-192309
    imap-eval coverage --policies my_run/ --include runs/eval/coverage__0__20261213-201500   # add to earlier results
    imap-eval voxels --policies interact_nav nav --ray               # jobs as Ray tasks (a local cluster)
    imap-eval voxels --policies frontier --ray auto --no-record      # ... on the cluster of `ray start`
    imap-eval ceiling --config conf/clutter/nav.yaml --scenes eval test
    imap-eval voxels --config conf/clutter/nav.yaml --policies frontier frontier_look --steps 1024 --episodes 5

--config sets the world (env section) the built-in policies act in and the mapper every policy maps
with; a checkpoint acts in the world it was trained in.

Shards: runs of the same protocol, seed and budget made apart (other policies, or other --scenes of
the same policies, e.g. on other machines) merge with --include; without --policies only the
included runs are merged:
    imap-eval occlusion --include runs/eval/occ_a runs/eval/occ_b --out runs/eval/occ

Every argument is checked before anything runs. ``--out`` must be new or empty; ``--overwrite``
replaces an earlier imap-eval output there (a directory with its settings.json), never other files.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

from imap import faults


def default_policies() -> list[str]:
    from imap.eval.policies import BUILTINS, shipped_checkpoints

    return list(BUILTINS) + list(shipped_checkpoints())


def main(argv=None) -> None:
    from imap import signals

    saved = signals.install()  # SIGINT/SIGTERM from here on: one line, 130/143, partial output undone
    import warnings

    saved_format = warnings.formatwarning
    warnings.formatwarning = _one_line_warning  # e.g. a worker that died and whose job runs again
    state = _OutState()
    try:
        faults.point("cli.start")
        _main(argv, state)
    except KeyboardInterrupt as err:
        signals.exit_interrupted("imap-eval", signals.signum_of(err), state.undo())
    except Exception as err:
        undone = state.undo()  # a bug too: its traceback, but no half-written --out left behind
        if not isinstance(err, _one_line_errors()):
            raise
        sys.exit(f"imap-eval: {err}" + (f" ({undone})" if undone else ""))
    except BaseException:  # SystemExit
        state.undo()
        raise
    finally:  # called in-process (tests, notebooks): the caller's signals and warnings back
        signals.restore(saved)
        warnings.formatwarning = saved_format


def _one_line_errors() -> tuple:
    """The errors that end ``imap-eval`` with their one line (not a traceback)."""
    errs = (ValueError, FileNotFoundError, KeyError, OSError)
    protocols = sys.modules.get("imap.eval.protocols")
    return errs + ((protocols.WorkerDied,) if protocols is not None else ())


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> str:
    return f"imap-eval: {category.__name__}: {message}\n"


def _main(argv, state: "_OutState") -> None:
    from imap.eval.defaults import DEFAULTS, PROTOCOLS

    p = argparse.ArgumentParser(prog="imap-eval", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("protocol", help=f"one of {', '.join(PROTOCOLS)}")
    p.add_argument("--policies", nargs="*", default=None,
                   help="policies to compare (default: the built-ins and every shipped checkpoint; "
                        "none with --include)")
    p.add_argument("--include", nargs="+", default=[],
                   help="earlier runs of this protocol (same seed and budget: shards by policy or by scene) whose "
                        "jobs join the tables and plots without being rerun")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed: fixes the episodes and action sampling")
    p.add_argument("--scenes", nargs="+", default=None, help="scenes or splits (default: the protocol's)")
    p.add_argument("--episodes", type=int, default=None, help="episodes per scene (default: the protocol's)")
    p.add_argument("--steps", type=int, default=None, help="steps per episode (default: the protocol's)")
    p.add_argument("--workers", type=int, default=None,
                   help="processes to run (policy, scene) jobs in, at most one per job (default: the CPUs this "
                        "process may use, or 1 for a run too short to pay for starting workers; with --ray and no "
                        "address: the local cluster's CPUs)")
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="run the jobs as Ray tasks: on a private local cluster (no ADDRESS), or on the cluster at "
                        "ADDRESS (auto: the one `ray start` made on this machine; host:port); needs the dist extra. "
                        "Every node needs imap, lavapipe and the checkpoints at the same paths (docs/scaling.md)")
    p.add_argument("--out", default=None, help="output directory, new or empty (default: "
                                                "runs/eval/<protocol>__<seed>__<time>)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an earlier imap-eval output in --out (refused for a directory imap-eval did "
                        "not write)")
    p.add_argument("--categories", nargs="+", default=[], help="voxels: only these object categories")
    p.add_argument("--completeness-every", type=int, default=None,
                   help="voxels/occlusion: steps between completeness evaluations")
    p.add_argument("--no-record", action="store_true", help="voxels/occlusion: no Rerun recordings")
    p.add_argument("--video", nargs="?", type=int, const=1, default=0, metavar="N",
                   help="film the first N episodes (default 1) of every (policy, scene) as WebM videos, rgb "
                        "beside the affordance channels: <out>/videos/<policy>/<scene>/")
    p.add_argument("--open-close", action="store_true", help="give the built-in baselines open/close actions")
    p.add_argument("--deterministic", action="store_true", help="checkpoints act by argmax instead of sampling")
    p.add_argument("--config", default=None,
                   help="a YAML config (e.g. conf/base.yaml) whose sections every env is built from: its mapping "
                        "section (mapping.mapper: voxel sizes, frame) maps every policy alike (default: the defaults)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    summary, out = _run(args, DEFAULTS, PROTOCOLS, state)
    state.done()
    print(_table(summary))
    print(f"wrote {out}/ (summary.json, *.csv, *.png)")


def _run(args, DEFAULTS, PROTOCOLS, state: "_OutState"):
    # the arguments that need no torch are checked before the heavy imports (a bad one: ~1 s, not ~10)
    from imap.sim.scenes import resolve_scenes

    if args.protocol not in PROTOCOLS:
        raise ValueError(f"unknown protocol {args.protocol!r}; choose one of {', '.join(PROTOCOLS)}")
    d = DEFAULTS[args.protocol]
    for name in ("episodes", "steps", "workers"):
        v = getattr(args, name)
        if v is not None and v < 1:
            raise ValueError(f"--{name} must be >= 1, got {v}")
    if args.completeness_every is not None and args.completeness_every < 0:
        raise ValueError(f"--completeness-every must be >= 0, got {args.completeness_every}")
    scenes = resolve_scenes(args.scenes or d["scenes"])
    if args.ray is not None:
        from imap.distributed import require_ray

        require_ray("imap-eval --ray")
    _check_categories(args.categories, args.protocol, scenes)
    if args.video < 0:
        raise ValueError(f"--video takes a number of episodes to film (>= 1; --video alone: 1), got {args.video}")
    from imap.eval.policies import resolve_policies
    from imap.eval.protocols import EvalSettings, run_protocol
    from imap.sim.render import RenderDeviceError

    if args.protocol == "ceiling":
        if args.policies or args.include:
            raise ValueError("the ceiling protocol evaluates the world, not policies: drop --policies/--include")
        args.policies = []
    if args.policies is None:
        names = [] if args.include else default_policies()
    else:
        names = args.policies
    policies = resolve_policies(names, args.open_close, args.deterministic)
    if args.protocol == "occlusion":
        from imap.eval.protocols import occlusion_groups

        occlusion_groups(scenes)
    config = {}
    if args.config is not None:
        from imap.config import load_config, to_container

        config = to_container(load_config(args.config))
        from imap.envs.kitchen_env import world_config
        from imap.factory import mapping_options, world_options

        try:  # the world and the mapper the jobs will build, checked before anything runs
            world_config(world_options(config.get("env", {}))).validate()
            mapping_options(config.get("mapping", {}))
        except ValueError as err:
            raise ValueError(f"--config {args.config}: {err}") from None
    s = EvalSettings(args.protocol, policies, None, seed=args.seed, scenes=scenes,
                     episodes=args.episodes or d["episodes"], steps=args.steps or d["steps"],
                     workers=args.workers,
                     completeness_every=(args.completeness_every if args.completeness_every is not None
                                         else d.get("completeness_every", 0)),
                     record=not args.no_record, categories=list(args.categories), progress=not args.no_progress,
                     include=list(args.include), config=config, ray=args.ray, video=int(args.video))
    from imap.eval.protocols import check_includes

    check_includes(s)  # every --include read and checked before --out is touched (--overwrite deletes it)
    out = s.out_dir = _prepare_out(args, state)
    faults.point("eval.out")
    try:
        return run_protocol(s), out
    except RenderDeviceError as err:
        raise ValueError(str(err)) from None


def _check_categories(categories: list[str], protocol: str, scenes: list[str]) -> None:
    """``--categories`` names object categories of the chosen scenes (voxels only)."""
    if not categories:
        return
    if protocol != "voxels":
        raise ValueError(f"--categories works with the voxels protocol only (got protocol {protocol!r})")
    from imap.sim.scenes import get_scene

    present = sorted({str(o.category) for s in scenes for o in get_scene(s).objects})
    lower = {c.lower() for c in present}
    unknown = [c for c in categories if c.lower() not in lower]
    if unknown:
        raise ValueError(f"unknown --categories {', '.join(unknown)}: the objects in {', '.join(scenes)} are of "
                         f"categories {', '.join(present)}")


class _OutState:
    """What this run did to ``--out``, so that an error or a signal can undo exactly that: remove the
    directory it made (or empty the one it found empty), and put back an earlier output that
    ``--overwrite`` had set aside. The earlier output is removed only once the new one is whole."""

    def __init__(self):
        self.out: Path | None = None
        self.made = False  # the directory did not exist before
        self.root: Path | None = None  # the highest directory this run made (out or a missing parent)
        self.backup: Path | None = None  # the earlier output --overwrite replaces, moved aside

    def undo(self) -> str:
        """Undo the partial output; returns what was done, for the one line ('' when nothing was)."""
        if self.out is None:
            return ""
        from imap import signals

        signals.ignore()  # a second Ctrl-C must not leave half of it undone
        out, self.out = self.out, None
        if self.made:
            shutil.rmtree(self.root or out, ignore_errors=True)
        elif out.is_dir():
            for child in out.iterdir():
                shutil.rmtree(child, ignore_errors=True) if child.is_dir() else child.unlink(missing_ok=True)
        if self.backup is not None:
            shutil.rmtree(out, ignore_errors=True)
            os.replace(self.backup, out)
            return f"{out} holds the earlier output again"
        return f"removed the partial output {out}"

    def done(self) -> None:
        if self.backup is not None:
            shutil.rmtree(self.backup, ignore_errors=True)
        self.out = self.backup = None


def _backup_path(out: Path) -> Path:
    return out.parent / f".{out.name}.imap-eval-replaced"


def _prepare_out(args, state: _OutState | None = None) -> Path:
    """The output directory, checked writable: new or empty, or (``--overwrite``) an earlier output,
    which is moved aside (``state.backup``) until the new one is written whole."""
    state = state if state is not None else _OutState()
    if args.out is None:
        stamp = f"{args.protocol}__{args.seed}__{time.strftime('%Y%m%d-%H%M%S')}"
        out, k = Path("runs") / "eval" / stamp, 1
        while out.exists():
            k += 1
            out = Path("runs") / "eval" / f"{stamp}-{k}"
    else:
        out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a directory: give a new or empty directory")
    backup = _backup_path(out)
    if backup.exists():
        raise ValueError(f"an earlier --overwrite of --out {out} was cut off: {backup} holds the output it was "
                         f"replacing; move it back to {out} or remove it, then run again")
    replace = False
    if out.is_dir() and any(out.iterdir()):
        if not args.overwrite:
            raise ValueError(f"--out {out} is not empty: give a new or empty directory, or --overwrite to replace "
                             "an earlier imap-eval output there")
        from imap.eval.protocols import INCOMPLETE_FILE

        if not ((out / "settings.json").is_file() or (out / INCOMPLETE_FILE).is_file()):
            raise ValueError(f"--out {out} is not empty and holds no imap-eval output (no settings.json): "
                             "--overwrite replaces only earlier imap-eval outputs; give a new or empty directory")
        if any(Path(i).resolve() == out.resolve() for i in args.include):
            raise ValueError(f"--out {out} is also an --include: --overwrite would delete the results it reads")
        replace = True
    made = not out.exists()
    missing = [p for p in (out.absolute(), *out.absolute().parents) if not p.exists()]
    parent = next((p for p in out.absolute().parents if p.exists()), None)
    if parent is not None and not parent.is_dir():
        raise ValueError(f"--out {out}: {parent} is a file, not a directory")
    try:
        if replace:  # stale recordings of the earlier run must not mix with the new ones
            os.replace(out, backup)
            state.backup = backup
            made = True
        state.out, state.made = out, made
        state.root = missing[-1] if missing else out
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as err:
        raise ValueError(f"cannot write to --out {out}: {err.strerror or err}; give a writable directory") from None
    return out


def _fmt(st: dict) -> str:
    return f"{st['mean']:.3f} ± {st['std']:.3f}"


def _table(summary: dict) -> str:
    """The headline numbers, one line per policy."""
    if summary["protocol"] == "ceiling":
        lines = [f"  {'all':<18} looking {summary['looking_ceiling']:.3f}   interaction {summary['interaction_ceiling']:.3f}"
                 f"   (raw ray shares {summary['raw']['looking']:.3f} / {summary['raw']['interaction']:.3f})"]
        lines += [f"  {sc:<18} looking {v['looking_ceiling']:.3f}   interaction {v['interaction_ceiling']:.3f}"
                  for sc, v in summary["per_scene"].items()]
        g = summary["gap"]
        if g:
            lines.append(f"  gap (interaction - looking): {g['mean']:+.3f}, kitchen-clustered 95 % CI "
                         f"[{g['ci95'][0]:+.3f}, {g['ci95'][1]:+.3f}] over {g['kitchens']} kitchens")
        lines.append(f"  {summary['cpu_s_per_episode']['mean']:.1f} s of one core per kitchen episode "
                     f"(max {summary['cpu_s_per_episode']['max']:.1f} s), {summary['objects']} objects, "
                     f"threshold {summary['threshold_m'] * 100:.0f} cm")
        return f"ceiling ({summary['wall_s']} s):\n" + "\n".join(lines)
    rows = []
    for label, s in summary["policies"].items():
        if summary["protocol"] == "coverage":
            T = summary["steps"]
            cells = [f"OC@{T} {_fmt(s[f'OC@{T}'])}", f"PC@{T} {_fmt(s[f'PC@{T}'])}"]
        elif summary["protocol"] == "voxels":
            cells = [f"voxels {_fmt(s['observed_voxels_final'])}", f"completeness {_fmt(s['completeness_final'])}",
                     f"SC {_fmt(s['SC'])}", f"OQ {_fmt(s['OQ'])}"]
        else:
            cells = [f"hidden voxels {_fmt(s['hidden_observed_voxels_final'])}",
                     f"hidden seen in {s['episodes_with_a_hidden_object_seen']:.0%} of episodes",
                     f"shelf completeness {_fmt(s['shelf_completeness_final'])}"]
        rows.append(f"  {label:<24} " + "   ".join(cells))
    for pair, metrics in (summary.get("paired") or {}).items():
        for m, d in metrics.items():
            k = d.get("kitchens") or d.get("seeds")
            if k:
                how = f"{k['kitchens']} kitchens" if "kitchens" in k else f"seeds {k['seeds']}"
                rows.append(f"  {pair}: {m} {k['mean']:+.4g} [{k['ci95'][0]:+.4g}, {k['ci95'][1]:+.4g}] "
                            f"({how}, 95 %)")
    return f"{summary['protocol']} ({summary['wall_s']} s):\n" + "\n".join(rows)


if __name__ == "__main__":
    main()
