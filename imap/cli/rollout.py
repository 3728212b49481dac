"""A short random-policy rollout on a config's env that writes observation images: a smoke test of
the whole simulator stack (``imap-train CONFIG --rollout``)."""

from __future__ import annotations

import time
from pathlib import Path

import torch
from tqdm import tqdm

from imap import keys
from imap.factory import build_env
from imap.viz import observation_panels, save_grid


def rollout(cfg, out_dir: Path) -> Path:
    """Run ``cfg.rollout.steps`` random (action-mask-respecting) steps; write a PNG of every
    ``cfg.rollout.image_every``-th observation. Returns the image path."""
    # the env the config describes (its env, reward and mapping sections), like every entry point's;
    # this loop picks its own mask-respecting actions, so no ActionMask
    env = build_env(cfg, num_envs=1, seed=int(cfg.seed), masked_actions=False)
    base = env.base_env
    gen = torch.Generator().manual_seed(int(cfg.seed))
    td = env.reset()
    rows, total_reward = [], 0.0
    t0 = time.perf_counter()
    for step in tqdm(range(int(cfg.rollout.steps)), desc="random rollout", unit="step"):
        mask = td[keys.ACTION_MASK][0]
        choices = torch.nonzero(mask).flatten()
        td[keys.ACTION] = choices[torch.randint(len(choices), (1,), generator=gen)]
        td = env.step(td)["next"]
        total_reward += float(td[keys.REWARD].sum())
        if step % int(cfg.rollout.image_every) == 0:
            obs = {k: td[k][0].numpy() for k in (keys.RGB, keys.DEPTH, keys.INSTANCE, keys.AFFORDANCE)}
            rows.append((f"step {step}", observation_panels(obs, base.cfg.affordances)))
        if td[keys.DONE].any():
            td = env.reset()
    dt = time.perf_counter() - t0
    path = save_grid(rows, out_dir / "rollout.png")
    k = base.kitchens[0]
    print(f"{cfg.rollout.steps} steps in {dt:.1f} s ({cfg.rollout.steps / dt:.0f} steps/s) on {k.spec.name}: "
          f"return {total_reward:.2f}, visited {int(td[keys.VISITED_CELLS])}/{int(td[keys.REACHABLE_CELLS])} cells")
    env.close()
    return path
