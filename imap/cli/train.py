"""``imap-train CONFIG [key=value ...]``: train the interactive exploration policy with PPO.

Examples:
    imap-train conf/interact_nav.yaml
    imap-train conf/nav.yaml train.frames=200000 env.num_envs=4
    imap-train conf/interact_nav.yaml resume=runs/interact_nav__0__20261213-120000
    imap-train conf/interact_nav.yaml --rollout      # a short random rollout that writes images
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from imap.config import ConfigError, load_config
from imap.sim.render import RenderDeviceError


def main(argv=None) -> None:
    p = argparse.ArgumentParser(prog="imap-train", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("config", help="a YAML config, e.g. conf/interact_nav.yaml")
    p.add_argument("overrides", nargs="*", help="dotted overrides, e.g. train.frames=200000 env.num_envs=4")
    p.add_argument("--rollout", action="store_true", help="only run a short random-policy rollout that writes images")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = p.parse_intermixed_args(argv)  # flags may stand between the config and its overrides
    try:
        cfg = load_config(args.config, args.overrides)
    except ConfigError as err:
        sys.exit(f"imap-train: {err}")
    if args.rollout:
        from imap.cli.rollout import rollout

        out = Path(cfg.run_dir) / f"{cfg.name}__rollout"
        out.mkdir(parents=True, exist_ok=True)
        print(f"wrote {rollout(cfg, out)}")
        return
    from imap.rl.trainer import resume_config, train

    try:
        if cfg.resume:  # the run's saved config wins; explicit overrides (e.g. train.frames) still apply
            cfg = resume_config(cfg.resume, args.overrides, schema=Path(args.config).parent / "base.yaml")
        train(cfg, resume=cfg.resume, progress=not args.no_progress)
    except (ValueError, FileNotFoundError, ConfigError, RenderDeviceError) as err:
        sys.exit(f"imap-train: {err}")


if __name__ == "__main__":
    main()
