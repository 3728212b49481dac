"""A value set in YAML reaches the same place whatever the entry point.

One config with unusual reward weights, voxel sizes and an unusual env option drives every entry
point that builds an env: training workers, ``Trainer.evaluate``, an ``imap-eval`` run, an
``imap-replay`` recording, ``imap-train --rollout`` and the ScanBot macro env. A spy on TorchRL's
``_step`` keeps every step of every kitchen env they build, and the test checks what arrived: each
step's reward is ``alpha * new_interaction + beta * new_cell + voxel_gain * voxel_gain`` with the
config's weights (so no other weighting happened on the way), the mapper integrates with the
config's voxel sizes, and the worlds run with the config's ``look_deg``.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from torchrl.envs import TransformedEnv

from imap import keys
from imap.config import load_config
from imap.envs import KitchenEnv
from imap.transforms import PanopticMapping

CONF = Path(__file__).resolve().parents[1] / "conf"
ALPHA, BETA, VOXEL = 0.7, 0.35, 0.003
OBJECT_VOXEL, BACKGROUND_VOXEL, LOOK_DEG = 0.031, 0.07, 10.0
OVERRIDES = [f"reward.alpha={ALPHA}", f"reward.beta={BETA}", f"reward.voxel_gain={VOXEL}",
             f"mapping.mapper.object_voxel_size={OBJECT_VOXEL}", f"mapping.mapper.background_voxel_size={BACKGROUND_VOXEL}",
             f"env.look_deg={LOOK_DEG}", "env.scenes=tiny_kitchen", "env.max_steps=30", "env.num_envs=2",
             "env.num_workers=1", "train.steps_per_env=8", "train.minibatch=8", "train.epochs=1",
             "train.eval_episodes=2", "train.eval_scenes=tiny_kitchen", "rollout.steps=12", "rollout.image_every=6"]


class Spy:
    """Every step of every kitchen env, after its transforms: ``(env, next_tensordict)``."""

    def __init__(self, monkeypatch):
        self.steps: list[tuple] = []
        self._inside = 0
        spy = self
        t_step, k_step = TransformedEnv._step, KitchenEnv._step

        def transformed_step(env, td):
            spy._inside += 1
            try:
                out = t_step(env, td)
            finally:
                spy._inside -= 1
            if isinstance(env.base_env, KitchenEnv):
                spy.steps.append((env, out.clone()))
            return out

        def kitchen_step(env, td):
            out = k_step(env, td)
            if not spy._inside:  # a bare KitchenEnv: what it returns is what its user sees
                spy.steps.append((env, out.clone()))
            return out

        monkeypatch.setattr(TransformedEnv, "_step", transformed_step)
        monkeypatch.setattr(KitchenEnv, "_step", kitchen_step)

    def take(self) -> list[tuple]:
        out, self.steps = self.steps, []
        return out


def _check_arrived(name: str, steps: list[tuple]) -> None:
    assert steps, f"{name}: no kitchen env was stepped"
    new_cells = voxels = 0.0
    for env, nxt in steps:
        base = getattr(env, "base_env", env)
        assert base.cfg.look_deg == LOOK_DEG, f"{name}: env.look_deg did not arrive ({base.cfg.look_deg})"
        assert keys.VOXEL_GAIN in nxt.keys(), f"{name}: the config's reward needs mapping, but no map was made"
        ni, nc, vg = (nxt.get(k).to(torch.float32) for k in (keys.NEW_INTERACTION, keys.NEW_CELL, keys.VOXEL_GAIN))
        expected = ALPHA * ni + BETA * nc + VOXEL * vg.reshape(ni.shape)
        torch.testing.assert_close(nxt.get(keys.REWARD), expected, msg=lambda m: f"{name}: the reward is not "
                                   f"{ALPHA} R_int + {BETA} R_nav + {VOXEL} R_voxel: {m}")
        new_cells, voxels = new_cells + float(nc.sum()), voxels + float(vg.sum())
        mapping = [t for t in env.transform if isinstance(t, PanopticMapping)]
        assert len(mapping) == 1, name
        for mapper in mapping[0].mappers:
            c = mapper.config
            assert (c.object_voxel_size, c.background_voxel_size) == (OBJECT_VOXEL, BACKGROUND_VOXEL), \
                f"{name}: the mapper runs with voxel sizes {c.object_voxel_size}, {c.background_voxel_size}"
            for sid in mapper.submaps.ids():
                sm = mapper.submaps.get(sid)
                assert sm.voxel_size == (BACKGROUND_VOXEL if sm.kind == "background" else OBJECT_VOXEL), name
    assert new_cells > 0 and voxels > 0, f"{name}: no new cell or no new voxel: the check compared zeros"


@pytest.mark.slow
def test_every_entry_point_gets_the_configs_values(tmp_path, monkeypatch):
    from imap.cli.eval import main as eval_main
    from imap.cli.replay import main as replay_main
    from imap.cli.train import main as train_main
    from imap.rl.trainer import RunPaths, Trainer, atomic_save
    from imap.scanbot.global_env import GlobalScanEnv

    cfg = load_config(CONF / "interact_nav_voxel.yaml", OVERRIDES + [f"run_dir={tmp_path}"])
    spy = Spy(monkeypatch)

    trainer = Trainer(cfg, RunPaths(tmp_path / "run"))
    collector = trainer.make_collector(16)
    try:
        trainer.update(next(iter(collector)))
    finally:
        collector.shutdown()
    _check_arrived("training workers", spy.take())

    trainer.evaluate()
    _check_arrived("Trainer.evaluate", spy.take())

    (tmp_path / "entry.yaml").write_text(OmegaConf.to_yaml(cfg))
    eval_main(["voxels", "--policies", "frontier", "--scenes", "tiny_kitchen", "--episodes", "1", "--steps", "30",
               "--no-record", "--config", str(tmp_path / "entry.yaml"), "--out", str(tmp_path / "eval"),
               "--no-progress"])
    _check_arrived("imap-eval", spy.take())

    atomic_save(trainer.state(), tmp_path / "policy.pt")
    replay_main(["--checkpoint", str(tmp_path / "policy.pt"), "--scene", "tiny_kitchen", "--steps", "12",
                 "--out", str(tmp_path / "replay"), "--check"])
    _check_arrived("imap-replay --checkpoint", spy.take())

    train_main([str(CONF / "interact_nav_voxel.yaml"), "--rollout", *OVERRIDES, f"run_dir={tmp_path}"])
    _check_arrived("imap-train --rollout", spy.take())

    macro = GlobalScanEnv("tiny_kitchen", num_envs=1, macro_steps=6, max_low_steps=12, seed=0, kitchen=cfg)
    try:
        td = macro.reset()
        td[keys.ACTION] = td[keys.ACTION_MASK].float().argmax(-1)
        macro.step(td)
    finally:
        macro.close()
    _check_arrived("ScanBot macro env", spy.take())
