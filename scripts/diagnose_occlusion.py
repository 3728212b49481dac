"""Why a policy does or does not take the occluding boxes of ``occlusion_shelf``.

For each policy, runs episodes of the occlusion scene (no mapping; episode starts drawn from
``--seed``, not the protocol's per-scene episode seeds) and counts, per step: whether
an occluder is in view, how far the agent stands from the shelf, whether ``take`` would act on an
occluder (the target rule), and what the policy did then. Prints one table; no files.

    python scripts/diagnose_occlusion.py interact_nav frontier [--episodes 5 --steps 400]
"""
from __future__ import annotations

import argparse

import numpy as np
import torch
from tqdm import tqdm

from imap import keys
from imap.eval.policies import build_policy, resolve_policy
from imap.eval.protocols import occlusion_groups
from imap.factory import build_env
from imap.sim.scenes import get_scene

SCENE = "occlusion_shelf"


def diagnose(label: str, episodes: int, steps: int, seed: int) -> dict:
    spec = resolve_policy(label)
    env = build_env(None, num_envs=episodes, seed=seed,
                    env={**spec.env, "scenes": SCENE, "max_steps": steps},
                    mapping={"enabled": False}, masked_actions=False)
    base = env.base_env
    take = base.actions.index("take")
    n = {"steps": 0, "box_in_view": 0, "box_px": 0, "near_shelf": 0, "box_target": 0,
         "took_box": 0, "take_feasible": 0, "took_other": 0}
    dist = []
    groups = occlusion_groups([SCENE])[SCENE]
    shelf = next(f for f in get_scene(SCENE).fixtures if f.name == groups["shelf"][0])
    shelf_xy = shelf.T_world_fixture[:2, 3]
    try:
        policy = build_policy(spec, env, seed=seed + 1)
        td = env.reset()
        policy.reset()
        k = base.kitchens[0]
        boxes = np.array([k.info(name).id for name in groups["occluders"]])
        with torch.no_grad():
            for _ in tqdm(range(steps), desc=label, leave=False):
                inst = td.get(keys.INSTANCE).reshape(episodes, -1).numpy()
                mask = td.get(keys.ACTION_MASK).reshape(episodes, -1).numpy()
                tgt = np.array([w.targets["take"] for w in base.worlds])
                pos = np.array([[w.agent.x, w.agent.y] for w in base.worlds])
                action = policy.act(td)
                a = action.reshape(episodes).numpy()
                in_view = np.isin(inst, boxes)
                n["steps"] += episodes
                n["box_in_view"] += int(in_view.any(1).sum())
                n["box_px"] += int(in_view.sum())
                d = np.hypot(pos[:, 0] - shelf_xy[0], pos[:, 1] - shelf_xy[1])
                dist.extend(d.tolist())
                n["near_shelf"] += int((d < 1.5).sum())
                is_box = np.isin(tgt, boxes)
                n["box_target"] += int(is_box.sum())
                n["took_box"] += int((is_box & (a == take)).sum())
                n["take_feasible"] += int(mask[:, take].sum())
                n["took_other"] += int((~is_box & mask[:, take] & (a == take)).sum())
                td.set(keys.ACTION, action)
                td = env.step(td).get("next")
    finally:
        env.close()
    n["median_dist_m"] = float(np.median(dist))
    return n


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("policies", nargs="+")
    p.add_argument("--episodes", type=int, default=5)
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    for label in a.policies:
        n = diagnose(label, a.episodes, a.steps, a.seed)
        s = n["steps"]
        print(f"{label}: {s} steps; occluder in view {n['box_in_view'] / s:.1%} of steps "
              f"({n['box_px'] / max(n['box_in_view'], 1):.0f} px when in view); within 1.5 m of the shelf "
              f"{n['near_shelf'] / s:.1%} (median distance {n['median_dist_m']:.2f} m); take would act on an "
              f"occluder {n['box_target'] / s:.1%} of steps, taken then {n['took_box']}/{n['box_target']}; "
              f"take feasible {n['take_feasible'] / s:.1%}, other objects taken {n['took_other']}")


if __name__ == "__main__":
    main()
