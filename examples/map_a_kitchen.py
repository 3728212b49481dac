"""Map a kitchen: ``KitchenEnv`` → TorchRL transforms → ``PanopticMapping`` → a Rerun recording.

The same chain imap's trainer and evaluation build with :func:`imap.factory.build_env`, composed by
hand here so that each piece is visible::

    python examples/map_a_kitchen.py --scene kitchen_eval_00 --steps 200 --out runs/examples/map
    imap-replay runs/examples/map/env0_ep0000.rrd      # the map in the Rerun viewer

Uniformly random actions; swap in a trained policy with
``imap.rl.checkpoint.load_policy("interact_nav")[0].policy`` as the rollout's policy.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def main(argv: list[str] | None = None) -> Path:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scene", default="kitchen_eval_00")
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("runs/examples/map"))
    a = p.parse_args(argv)

    import torch
    from torchrl.envs import Compose, InitTracker, TransformedEnv

    from imap import keys
    from imap.envs import KitchenEnv
    from imap.transforms import CoverageMetrics, MapCompleteness, MapRecording, PanopticMapping

    # the simulator as a batched TorchRL env (one kitchen here), the episode ending after --steps
    kitchen = KitchenEnv({"scenes": a.scene, "max_steps": a.steps}, num_envs=1, seed=a.seed)
    # the mapper is a transform: it fuses every frame into per-object TSDF submaps; the next one scores
    # their completeness every 10 steps, and a sink after them writes the episode to a Rerun recording
    mapping = PanopticMapping()
    completeness = MapCompleteness(mapping, every=10)
    recording = MapRecording(mapping, completeness, a.out, label="random")
    env = TransformedEnv(kitchen, Compose(InitTracker(), mapping, completeness, CoverageMetrics(), recording))
    try:
        torch.manual_seed(a.seed)
        td = env.rollout(a.steps, break_when_any_done=True)  # no policy: uniformly random actions
        last = td[..., -1]["next"]
        observed = last[keys.OBSERVED_VOXELS][0]
        names = {f.id: f.name for f in kitchen.kitchens[0].infos[1:] if f.kind == "object"}
        top = sorted(((int(observed[i]), n) for i, n in names.items()), reverse=True)[:5]
        print(f"{td.shape[-1]} steps on {a.scene}: {int(last[keys.MAP_OBSERVED_VOXELS])} voxels mapped, "
              f"PC {float(last[keys.POSITION_COVERAGE]):.2f}; most observed objects: "
              + ", ".join(f"{n} ({v})" for v, n in top))
        path = recording.close_recordings()[-1]
    finally:
        env.close()
    print(f"recording: {path}  (open it with: imap-replay {path})")
    return path


if __name__ == "__main__":
    main()
