"""What a policy does with its actions: how often each is chosen, how often ``take``/``put``/
``open``/``close`` could have succeeded (the action mask knows), and how often the policy chose them
when they could — the measurements behind "it learned *when* to take, not *where* to go to take"."""

from __future__ import annotations

import numpy as np

_INTERACTIONS = ("take", "put", "open", "close")


def action_statistics(results: list[dict]) -> dict:
    """Action statistics over the episodes of several :func:`imap.eval.runner.run_job` results.

    Returns ``{"frames": N, "chosen": {action: share of steps}, "success": {action: share of its
    choices that succeeded}, <interaction>: {"feasible": share of steps where it would succeed,
    "chosen_if_feasible": P(chosen | feasible), "chosen_if_infeasible": P(chosen | not feasible)}}``
    (``nan`` where a share has no steps). ``take`` also has ``successes_per_episode``,
    ``objects_per_episode`` (distinct objects taken, from ``interacted`` and the id tables) and
    ``per_object`` (their ratio: 1 when no object is taken twice).
    """
    names = results[0]["action_names"]
    if any(r["action_names"] != names for r in results):
        raise ValueError("action_statistics needs results with the same actions")
    a = np.concatenate([r["actions"].reshape(-1) for r in results])
    m = np.concatenate([r["action_mask"].reshape(-1, len(names)) for r in results])
    ok = np.concatenate([r["action_success"].reshape(-1) for r in results])
    share = lambda x: float(x.mean()) if x.size else float("nan")  # noqa: E731
    out = {"frames": int(a.size),
           "chosen": {n: share(a == i) for i, n in enumerate(names)},
           "success": {n: share(ok[a == i]) for i, n in enumerate(names)}}
    for i, n in enumerate(names):
        if n in _INTERACTIONS:
            chosen = a == i
            out[n] = {"feasible": share(m[:, i]), "chosen_if_feasible": share(chosen[m[:, i]]),
                      "chosen_if_infeasible": share(chosen[~m[:, i]])}
    if "take" in names:
        t = names.index("take")
        episodes = sum(r["actions"].shape[0] for r in results)
        successes = sum(int(((r["actions"] == t) & r["action_success"]).sum()) for r in results)
        objects = 0
        for r in results:
            for e, ids in enumerate(r["ids"]):
                pick = [o["id"] for o in ids if o["pickupable"]]  # interacted also marks opened parts
                objects += int(r["interacted"][e, pick].sum())
        out["take"].update(successes_per_episode=successes / episodes, objects_per_episode=objects / episodes,
                           per_object=successes / objects if objects else float("nan"))
    return out
