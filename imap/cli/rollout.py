"""A short random-policy rollout on a config's env that writes observation images: a smoke test of
the whole simulator stack (``imap-train CONFIG --rollout``)."""

from __future__ import annotations

import time
from pathlib import Path

import torch
from tqdm import tqdm

from imap.envs import KitchenEnv
from imap.viz import observation_panels, save_grid


def env_from_config(cfg, num_envs: int | None = 1, **kw) -> KitchenEnv:
    """The KitchenEnv described by the ``env`` section of a loaded config."""
    from imap.rl.envs import world_options

    return KitchenEnv(world_options(cfg.env), num_envs=num_envs, alpha=cfg.reward.alpha, beta=cfg.reward.beta, seed=cfg.seed, **kw)


def rollout(cfg, out_dir: Path) -> Path:
    """Run ``cfg.rollout.steps`` random (action-mask-respecting) steps; write a PNG of every
    ``cfg.rollout.image_every``-th observation. Returns the image path."""
    env = env_from_config(cfg, num_envs=1)
    gen = torch.Generator().manual_seed(int(cfg.seed))
    td = env.reset()
    rows, total_reward = [], 0.0
    t0 = time.perf_counter()
    for step in tqdm(range(int(cfg.rollout.steps)), desc="random rollout", unit="step"):
        mask = td["action_mask"][0]
        choices = torch.nonzero(mask).flatten()
        td["action"] = choices[torch.randint(len(choices), (1,), generator=gen)]
        td = env.step(td)["next"]
        total_reward += float(td["reward"].sum())
        if step % int(cfg.rollout.image_every) == 0:
            obs = {k: td[k][0].numpy() for k in ("rgb", "depth", "instance", "affordance")}
            rows.append((f"step {step}", observation_panels(obs, env.cfg.affordances)))
        if td["done"].any():
            td = env.reset()
    dt = time.perf_counter() - t0
    path = save_grid(rows, out_dir / "rollout.png")
    k = env.kitchens[0]
    print(f"{cfg.rollout.steps} steps in {dt:.1f} s ({cfg.rollout.steps / dt:.0f} steps/s) on {k.spec.name}: "
          f"return {total_reward:.2f}, visited {int(td['visited_cells'])}/{int(td['reachable_cells'])} cells")
    env.close()
    return path
