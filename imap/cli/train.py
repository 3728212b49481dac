"""``imap-train CONFIG [key=value ...]``: train the interactive exploration policy with PPO.

Examples:
    imap-train conf/interact_nav.yaml
    imap-train conf/nav.yaml train.frames=200000 env.num_envs=4
    imap-train conf/interact_nav.yaml resume=runs/interact_nav__0__20261213-120000
    imap-train conf/interact_nav.yaml --rollout      # a short random rollout that writes images
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from imap.config import ConfigError, load_config, validate
from imap.sim.render import RenderDeviceError


def main(argv=None) -> None:
    p = argparse.ArgumentParser(prog="imap-train", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("config", help="a YAML config, e.g. conf/interact_nav.yaml")
    p.add_argument("overrides", nargs="*", help="dotted overrides, e.g. train.frames=200000 env.num_envs=4")
    p.add_argument("--rollout", action="store_true", help="only run a short random-policy rollout that writes images")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = p.parse_intermixed_args(argv)  # flags may stand between the config and its overrides
    try:
        _main(args)
    except KeyboardInterrupt:  # outside a run (imports, config): nothing to keep
        sys.exit("imap-train: interrupted")


def _main(args) -> None:
    try:
        # a resume's command line is checked once merged with the run's own config (below)
        cfg = load_config(args.config, args.overrides, check=False)
        resuming = cfg.resume is not None and str(cfg.resume).strip() != ""
        if not resuming:
            validate(cfg)
    except ConfigError as err:
        sys.exit(f"imap-train: {err}")
    from imap.rl.checkpoint import CheckpointError
    from imap.rl.trainer import RunDirError, TrainingInterrupted, resume_config, train

    try:
        if args.rollout:
            from imap.cli.rollout import rollout

            out = Path(cfg.run_dir) / f"{cfg.name}__rollout"
            out.mkdir(parents=True, exist_ok=True)
            print(f"wrote {rollout(cfg, out)}")
            return
        if resuming:  # the run's saved config wins; explicit overrides (e.g. train.frames) still apply
            cfg = resume_config(cfg.resume, args.overrides, schema=Path(args.config).parent / "base.yaml")
        train(cfg, resume=cfg.resume, progress=not args.no_progress)
    except TrainingInterrupted as stop:
        if stop.removed or stop.checkpoint_frames is None:
            msg = (f"interrupted at {stop.frames} frames, before the first checkpoint: nothing to resume "
                   f"(removed {stop.run})")
        else:
            msg = (f"interrupted at {stop.frames} frames; the checkpoint at {stop.checkpoint_frames} frames is intact. "
                   f"Resume with: imap-train {shlex.quote(args.config)} resume={shlex.quote(str(stop.run))}")
        print(f"imap-train: {msg}", file=sys.stderr, flush=True)
        sys.exit(128 + stop.signum)
    except (ValueError, FileNotFoundError, ConfigError, CheckpointError, RenderDeviceError, RunDirError,
            OSError) as err:
        sys.exit(f"imap-train: {err}")


if __name__ == "__main__":
    main()
