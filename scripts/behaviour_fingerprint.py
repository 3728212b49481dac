"""Record what every entry point computes on a fixed short episode, to check that a refactor changes
no behaviour: run it on the code before and after, then compare the two files.

    PYTHONPATH=$PWD python scripts/behaviour_fingerprint.py record before.npz
    PYTHONPATH=$PWD python scripts/behaviour_fingerprint.py compare before.npz after.npz

Recorded (all on ``tiny_kitchen``, fixed seeds, a few dozen steps): the ``imap-eval`` job arrays of the
random, frontier, autoscan and shipped ``interact_nav`` policies with mapping; the per-step rewards,
reward components, voxel gains, action masks and image and affordance sums of a frontier-policy
rollout (it takes, puts and opens) in the training env of ``interact_nav_voxel`` (mapping and the
voxel term on) and of ``interact_nav_openclose``; ``Trainer.evaluate``; the ``--rollout`` image; an
``imap-replay`` recording's row counts; two ScanBot macro steps. The builder's API changed with
issue 14, so the few calls that differ are chosen by what the code provides.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

import imap

ROOT = Path(imap.__file__).resolve().parents[1]  # the checkout being fingerprinted
SCENE = "tiny_kitchen"


def _cfg(name: str, *overrides: str):
    from imap.config import load_config

    return load_config(ROOT / "conf" / f"{name}.yaml", [f"env.scenes={SCENE}", *overrides])


def eval_arrays(out: dict) -> None:
    from imap.eval import Job, resolve_policy, run_job

    for name in ("random", "frontier", "autoscan", "interact_nav"):
        res = run_job(Job(resolve_policy(name), SCENE, 2, 40, seed=0, mapping=True, completeness_every=10))
        for k in ("object_coverage", "position_coverage", "observed_voxels", "completeness", "episode_seeds",
                  "interacted", "interactable", "reachable"):
            out[f"eval/{name}/{k}"] = np.asarray(res[k])
        out[f"eval/{name}/SC_OQ"] = np.array([[m["SC"], m["OQ"]] for m in res["scene_metrics"]])


def _training_env(cfg, num_envs: int, seed: int):
    try:
        from imap.factory import TRAINING_EXCLUDE, build_env

        return build_env(cfg, num_envs=num_envs, seed=seed, exclude=TRAINING_EXCLUDE)
    except ImportError:  # before issue 14
        from imap.config import to_container
        from imap.rl.envs import build_env

        return build_env(to_container(cfg.env), to_container(cfg.reward), num_envs, seed,
                         masked_actions=bool(cfg.model.masked_actions), mapping_cfg=to_container(cfg.mapping))


def training_rollout(out: dict, config: str = "interact_nav_voxel", tag: str = "train") -> None:
    cfg = _cfg(config, "env.max_steps=40")
    env = _training_env(cfg, 2, 7)
    from imap.eval.policies import FrontierPolicy

    rows = {k: [] for k in ("reward", "new_interaction", "new_cell", "voxel_gain", "episode_reward",
                            "object_coverage", "position_coverage", "action_mask", "rgb_sum", "action")}
    try:
        td = env.reset()
        policy = FrontierPolicy(env, seed=3)  # scripted: it takes and puts, so every reward term occurs
        policy.reset()
        for _ in range(40):
            act = policy.act(td)
            td["action"] = act
            td = env.step(td)
            nxt = td["next"]
            for k in ("reward", "new_interaction", "new_cell", "voxel_gain", "episode_reward", "object_coverage",
                      "position_coverage"):
                if k in nxt.keys():  # voxel_gain: with mapping only
                    rows[k].append(nxt[k].reshape(-1).numpy().copy())
            rows["action_mask"].append(nxt["action_mask"].numpy().copy())
            rows.setdefault("affordance_sum", []).append(nxt["affordance"].reshape(2, nxt["affordance"].shape[1], -1)
                                                         .sum(-1).numpy())
            rows["rgb_sum"].append(nxt["rgb"].reshape(2, -1).sum(-1).numpy())
            rows["action"].append(act.numpy())
            from torchrl.envs.utils import step_mdp

            td = step_mdp(td)
    finally:
        env.close()
    for k, v in rows.items():
        if v:
            out[f"{tag}/{k}"] = np.stack(v)


def openclose_rollout(out: dict) -> None:
    """The same with open / close (the frontier policy opens whatever it can)."""
    training_rollout(out, "interact_nav_openclose", "openclose")


def trainer_evaluate(out: dict) -> None:
    from imap.rl.trainer import RunPaths, Trainer

    cfg = _cfg("interact_nav", "env.max_steps=20", "train.eval_episodes=2", f"train.eval_scenes={SCENE}")
    with tempfile.TemporaryDirectory() as d:
        ev = Trainer(cfg, RunPaths(Path(d))).evaluate()
    out["trainer_evaluate"] = np.array([ev[k] for k in sorted(ev)])


def cli_rollout(out: dict) -> None:
    import matplotlib.image as mpimg

    from imap.cli.rollout import rollout

    cfg = _cfg("interact_nav", "rollout.steps=12", "rollout.image_every=6")
    with tempfile.TemporaryDirectory() as d:
        path = rollout(cfg, Path(d))
        out["rollout/png"] = mpimg.imread(path)


def replay_record(out: dict) -> None:
    from imap.io.rerun import summarize_rrd
    from imap.rl.record import record_episode

    with tempfile.TemporaryDirectory() as d:
        torch.manual_seed(0)
        path = record_episode(None, SCENE, d, seed=1, steps=12, mesh_every=6)
        s = summarize_rrd(path)
    out["replay/rows"] = np.array([e["rows"] for e in s["entities"].values()])


def scanbot_macro(out: dict) -> None:
    from imap.config import load_config
    from imap.scanbot.train_global import make_env

    cfg = load_config(ROOT / "conf" / "scanbot_global.yaml",
                      [f"env.scenes={SCENE}", "env.num_envs=1", "env.macro_steps=15", "env.max_low_steps=40"],
                      schema=ROOT / "conf" / "scanbot_global.yaml")
    env = make_env(cfg)
    try:
        td = env.reset()
        rewards, masks = [], [td["action_mask"].numpy().copy()]
        for _ in range(2):
            feasible = torch.nonzero(td["action_mask"][0]).flatten()
            td["action"] = feasible[len(feasible) // 2].reshape(1)
            td = env.step(td)["next"]
            rewards.append(td["reward"].numpy().copy())
            masks.append(td["action_mask"].numpy().copy())
        out["scanbot/reward"] = np.stack(rewards)
        out["scanbot/mask"] = np.stack(masks)
        out["scanbot/quality_map_sum"] = np.array(float(td["quality_map"].sum()))
    finally:
        env.close()


def record(path: str) -> None:
    out: dict = {}
    # the recording first: a resting object's logged pose changes by ~1e-5 m with what the process
    # simulated before (PhysX settling), on the code before issue 14 as after, which changes its row count
    for fn in (replay_record, eval_arrays, training_rollout, openclose_rollout, trainer_evaluate, cli_rollout,
               scanbot_macro):
        fn(out)
        print(f"{fn.__name__}: done", flush=True)
    np.savez_compressed(path, **out)
    print(f"wrote {path}: {len(out)} arrays")


def compare(a: str, b: str) -> int:
    A, B = np.load(a), np.load(b)
    bad = []
    for k in sorted(set(A.files) | set(B.files)):
        if k not in A.files or k not in B.files:
            bad.append(f"{k}: only in {'before' if k in A.files else 'after'}")
        elif A[k].shape != B[k].shape or not np.array_equal(A[k], B[k], equal_nan=A[k].dtype.kind == "f"):
            bad.append(f"{k}: differs")
    print("\n".join(bad) if bad else f"identical: {len(A.files)} arrays")
    return 1 if bad else 0


if __name__ == "__main__":
    if len(sys.argv) >= 3 and sys.argv[1] == "record":
        record(sys.argv[2])
    elif len(sys.argv) >= 4 and sys.argv[1] == "compare":
        sys.exit(compare(sys.argv[2], sys.argv[3]))
    else:
        sys.exit(__doc__)
