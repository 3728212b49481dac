"""What a batch says about the policy, for the metrics row: episode ends (return, OC, PC), how the
interaction actions were used, and the periodic evaluation's fixed episodes."""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDict

from imap import keys


def episode_stats(batch: TensorDict) -> dict:
    """Episodes that ended in ``batch``: their count and mean return, object and position coverage."""
    done = batch.get(("next", keys.DONE)).squeeze(-1)
    if not done.any():
        return {"episodes": 0}
    nxt = batch.get("next")
    return {"episodes": int(done.sum()),
            "episode_return": float(nxt.get(keys.EPISODE_REWARD)[done].mean()),
            "object_coverage": float(nxt.get(keys.OBJECT_COVERAGE)[done].mean()),
            "position_coverage": float(nxt.get(keys.POSITION_COVERAGE)[done].mean())}


def action_stats(batch: TensorDict, actions: tuple[str, ...], reward, advantage: torch.Tensor | None) -> dict:
    """How the batch used the interaction actions: the share of steps that chose ``take``, that
    could have taken (the action mask), P(take | feasible), the same for ``put``; the mean
    advantage (``advantage``: the update's, in the batch's (env, step) order) of taking against
    doing something else where taking was feasible; and the mean weighted reward terms per step
    (``alpha * new_interaction``, ``beta * new_cell``, ``voxel_gain * <voxel_key>``; ``reward``: the
    config's section)."""
    a = batch.get(keys.ACTION).reshape(-1)
    out = {}
    nxt = batch.get("next")
    out["reward_int"] = float(reward.alpha) * float(nxt.get(keys.NEW_INTERACTION).float().mean())
    out["reward_nav"] = float(reward.beta) * float(nxt.get(keys.NEW_CELL).float().mean())
    voxel_key = str(reward.get("voxel_key", keys.VOXEL_GAIN))
    if float(reward.voxel_gain) > 0 and voxel_key in nxt.keys():
        out["reward_voxel"] = float(reward.voxel_gain) * float(nxt.get(voxel_key).float().mean())
    if "take" not in actions or keys.ACTION_MASK not in batch.keys():
        return out
    mask = batch.get(keys.ACTION_MASK).reshape(a.numel(), -1)
    adv = advantage.reshape(-1) if advantage is not None and advantage.numel() == a.numel() else None
    for n in ("take", "put"):
        i = actions.index(n)
        chosen, feas = a == i, mask[:, i]
        if n == "take":
            out["take_chosen"] = float(chosen.float().mean())
        out[f"{n}_feasible"] = float(feas.float().mean())
        if feas.any():
            out[f"{n}_chosen_if_feasible"] = float(chosen[feas].float().mean())
        if n == "take" and adv is not None:
            if (feas & chosen).any():
                out["adv_take_if_feasible"] = float(adv[feas & chosen].mean())
            if (feas & ~chosen).any():
                out["adv_other_if_take_feasible"] = float(adv[feas & ~chosen].mean())
    return out


def evaluate(cfg, policy, run_root: str | Path | None = None, frames: int = 0) -> dict:
    """Fixed episodes on ``train.eval_scenes``: the same episode seeds and the same action-sampling
    seed every time, so evaluations differ only through ``policy``. Actions are sampled (the argmax
    of an untrained or entropic discrete policy repeats one action forever). With
    ``train.eval_video`` and ``run_root``, the first episode is filmed into
    ``<run_root>/videos/eval_<frames>/`` (``"eval_video"`` in the result: its path)."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from imap.factory import TRAINING_EXCLUDE, build_env

    t = cfg.train
    video_dir = None
    if run_root is not None and bool(t.get("eval_video", False)):
        video_dir = Path(run_root) / "videos" / f"eval_{int(frames):09d}"
    label = str(cfg.get("name") or "policy")
    env = build_env(cfg, num_envs=int(t.eval_episodes), seed=12345, env={"scenes": t.eval_scenes},
                    exclude=TRAINING_EXCLUDE, video_dir=video_dir, video_envs=1, record_label=label)
    try:
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM), torch.random.fork_rng():
            torch.manual_seed(2024)
            td = env.rollout(int(cfg.env.max_steps), policy, break_when_any_done=True)
        last = td[..., -1].get("next")
        out = {"eval_return": float(last.get(keys.EPISODE_REWARD).mean()),
               "eval_object_coverage": float(last.get(keys.OBJECT_COVERAGE).mean()),
               "eval_position_coverage": float(last.get(keys.POSITION_COVERAGE).mean())}
    finally:
        films = _close_videos(env)
        env.close()
    if films:
        out["eval_video"] = str(films[0])
    return out


def _close_videos(env) -> list:
    from imap.factory import find_transform
    from imap.transforms.video import EpisodeVideo

    t = find_transform(env, EpisodeVideo)
    return t.close_videos() if t is not None else []
