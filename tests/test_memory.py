"""The recurrent policy (``model.memory: gru``): TorchRL's GRUModule, primer and InitTracker wired into
the env, state reset at episode start, sequence minibatches in PPO, a task only memory can solve, and
the whole path on a real kitchen: train, resume, export, evaluate, record."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, InitTracker, TransformedEnv
from torchrl.envs.utils import check_env_specs
from torchrl.modules import GRUModule, set_recurrent_mode

from imap import keys
from imap.config import ConfigError, load_config
from imap.models.policy import make_policy
from imap.transforms import memory_primer

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
TINY = ["env.scenes=tiny_kitchen", "env.num_envs=2", "env.num_workers=1", "train.steps_per_env=32",
        "train.minibatch=32", "train.epochs=2", "env.max_steps=40", "train.eval_episodes=2", "+model=gru",
        "train.sequence=16"]


def _gru_policy(n_actions=7, **model):
    return make_policy(5, (80, 80), n_actions, {"memory": "gru", "memory_size": 16, "hidden": 32, "head_hidden": 32,
                                                "channels": [8], "kernels": [8], "strides": [8], **model}, obs_key=None)


def _obs(n, *shape, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict({keys.RGB: torch.randint(0, 256, (*shape, n, 3, 80, 80), dtype=torch.uint8, generator=g),
                       keys.AFFORDANCE: torch.randint(0, 2, (*shape, n, 2, 80, 80), dtype=torch.uint8, generator=g)},
                      [*shape, n])


def test_primer_is_torchrls_for_the_gru():
    gru = GRUModule(input_size=32, hidden_size=16, in_keys=["x", keys.RECURRENT_STATE, keys.IS_INIT],
                    out_keys=["y", ("next", keys.RECURRENT_STATE)])
    theirs, ours = gru.make_tensordict_primer(), memory_primer(16)
    assert theirs.primers[keys.RECURRENT_STATE] == ours.primers[keys.RECURRENT_STATE]
    with pytest.raises(ValueError, match="memory_size must be a positive integer"):
        memory_primer(0)


def test_bad_memory_options_fail_at_start():
    with pytest.raises(ConfigError, match="model.memory must be one of none, gru"):
        load_config(CONF / "interact_nav.yaml", ["model.memory=lstm"])
    with pytest.raises(ConfigError, match=r"train.sequence \(48\) must divide train.steps_per_env \(256\)"):
        load_config(CONF / "interact_nav.yaml", ["+model=gru", "train.sequence=48"])
    cfg = load_config(CONF / "interact_nav.yaml", ["+model=gru"])
    assert cfg.model.memory == "gru" and cfg.model.memory_size == 256 and cfg.train.sequence == 32


def test_state_is_reset_at_episode_start_step_by_step_and_in_sequences():
    torch.manual_seed(0)
    m = _gru_policy()
    n, L = 3, 6
    seq = _obs(n, seed=1).unsqueeze(1).expand(n, L).clone()
    seq = TensorDict({k: torch.randint(0, 256 if k == keys.RGB else 2, v.shape, dtype=torch.uint8)
                      for k, v in seq.items()}, [n, L])
    init = torch.zeros(n, L, 1, dtype=torch.bool)
    init[:, 0] = True
    init[1, 3] = True  # env 1 starts a new episode at step 3
    seq.set(keys.IS_INIT, init)
    # step by step, as in collection: the state carried, zeroed by is_init
    state = torch.randn(n, 1, 16)  # garbage: is_init at step 0 must wipe it
    step_out, states = [], []
    with torch.no_grad():
        for t in range(L):
            td = seq[:, t].clone()
            td.set(keys.RECURRENT_STATE, state)
            states.append(state)
            out = m.trunk(td)
            step_out.append(out[keys.HIDDEN])
            state = out["next", keys.RECURRENT_STATE]
    step_out = torch.stack(step_out, 1)
    # a fresh episode of env 1 from step 3 gives the same features as the same frames with a zero start
    with torch.no_grad():
        fresh = seq[1:2, 3:].clone()
        fresh.set(keys.RECURRENT_STATE, torch.zeros(1, L - 3, 1, 16))
        with set_recurrent_mode(True):
            alone = m.trunk(fresh)[keys.HIDDEN]
    torch.testing.assert_close(step_out[1:2, 3:], alone)
    # in recurrent mode (the PPO update) on the stored states: the same features as step by step
    stored = seq.clone()
    stored.set(keys.RECURRENT_STATE, torch.where(init.unsqueeze(-1), 0.0, torch.stack(states, 1)))
    with torch.no_grad(), set_recurrent_mode(True):
        replay = m.trunk(stored)[keys.HIDDEN]
    torch.testing.assert_close(replay, step_out)
    # and the state did carry information: without the reset at step 3 env 1 would have differed
    assert not torch.allclose(step_out[1, 3], step_out[0, 3])


_CUE_HW = 20  # image size of the cue task (the trainer takes it from env.camera)


class _CueEnv(EnvBase):
    """A cue to remember: step 0 shows a red or a green image, then ``gap`` grey steps, then a blue
    query; choosing action 0 (red) or 1 (green) at the query pays 1 if it matches the cue, and the
    episode ends. Without memory the query step looks the same whatever the cue (at best 1/2)."""

    def __init__(self, n: int, gap: int = 3, seed: int = 0):
        super().__init__(batch_size=torch.Size([n]))
        self.n, self.gap = n, gap
        self.gen = torch.Generator().manual_seed(seed)
        self.observation_spec = Composite(
            {keys.RGB: Bounded(0, 255, shape=(n, 3, _CUE_HW, _CUE_HW), dtype=torch.uint8),
             keys.AFFORDANCE: Bounded(0, 1, shape=(n, 2, _CUE_HW, _CUE_HW), dtype=torch.uint8)}, shape=(n,))
        self.action_spec = Categorical(7, shape=(n,))
        self.reward_spec = Unbounded(shape=(n, 1))
        self.cue = torch.zeros(n, dtype=torch.long)
        self.t = torch.zeros(n, dtype=torch.long)

    def _image(self):
        rgb = torch.full((self.n, 3, _CUE_HW, _CUE_HW), 128, dtype=torch.uint8)
        first, query = self.t == 0, self.t == self.gap + 1
        rgb[first] = 0
        rgb[first, self.cue[first]] = 255  # red (channel 0) or green (channel 1)
        rgb[query] = 0
        rgb[query, 2] = 255
        return TensorDict({keys.RGB: rgb, keys.AFFORDANCE: torch.zeros(self.n, 2, _CUE_HW, _CUE_HW, dtype=torch.uint8)},
                          [self.n])

    def _reset(self, td):
        mask = td.get("_reset").reshape(-1) if td is not None and "_reset" in td.keys() else torch.ones(self.n, dtype=torch.bool)
        self.cue[mask] = torch.randint(0, 2, (int(mask.sum()),), generator=self.gen)
        self.t[mask] = 0
        out = self._image()
        out.set(keys.DONE, torch.zeros(self.n, 1, dtype=torch.bool))
        out.set(keys.TERMINATED, torch.zeros(self.n, 1, dtype=torch.bool))
        return out

    def _step(self, td):
        a = td.get(keys.ACTION)
        query = self.t == self.gap + 1
        reward = (query & (a == self.cue)).float().unsqueeze(-1)
        self.t = self.t + 1
        out = self._image()
        out.set(keys.REWARD, reward)
        out.set(keys.DONE, query.unsqueeze(-1))
        out.set(keys.TERMINATED, query.unsqueeze(-1))
        return out

    def _set_seed(self, seed):
        self.gen.manual_seed(int(seed or 0))


def _train_on_cues(memory: str, tmp_path, batches: int = 30, log=None) -> float:
    """PPO through the trainer's own update on the cue task; the share of queries answered right in
    the last batches."""
    from torchrl.collectors import Collector

    from imap.rl.trainer import RunPaths, Trainer

    over = ["env.scenes=tiny_kitchen", "env.num_envs=16", "env.num_workers=1", "train.steps_per_env=40",
            "train.minibatch=160", "train.epochs=4", "train.lr=1e-3", "train.sequence=10", "model.hidden=32",
            "model.head_hidden=32", "model.channels=[8]", "model.kernels=[5]", "model.strides=[5]",
            f"model.memory={memory}", "model.memory_size=16", "train.entropy_coef=0.003",
            f"env.camera.width={_CUE_HW}", f"env.camera.height={_CUE_HW}"]
    tr = Trainer(load_config(CONF / "interact_nav.yaml", over), RunPaths(tmp_path))
    env = TransformedEnv(_CueEnv(16, seed=1), InitTracker())
    if memory == "gru":
        env.append_transform(memory_primer(16))
    check_env_specs(env)
    collector = Collector(env, tr.modules.collect_policy, frames_per_batch=640, total_frames=640 * batches)
    scores = []
    try:
        for batch in collector:
            nxt = batch.get("next")
            done = nxt.get(keys.DONE).squeeze(-1)
            scores.append(float(nxt.get(keys.REWARD).squeeze(-1)[done].mean()))
            if log is not None:
                log(len(scores), scores[-1])
            tr.update(batch)
            collector.update_policy_weights_()
    finally:
        collector.shutdown()
    return sum(scores[-5:]) / 5


@pytest.mark.slow
def test_the_gru_learns_a_cue_that_the_cnn_cannot(tmp_path):
    gru = _train_on_cues("gru", tmp_path / "gru")
    cnn = _train_on_cues("none", tmp_path / "cnn")
    assert cnn < 0.7, cnn  # a memoryless policy: at best one query in two
    assert gru > 0.85, gru  # 0.97 over batches 26-30 (0.15 at the start, 0.5 until batch ~20)


@pytest.mark.slow
def test_gru_on_a_real_kitchen_trains_resumes_exports_evaluates_and_records(tmp_path):
    from imap.eval.policies import CheckpointPolicy
    from imap.factory import TRAINING_EXCLUDE, build_env
    from imap.rl.checkpoint import load_policy
    from imap.rl.export import export_policy
    from imap.rl.record import record_episode
    from imap.rl.trainer import resume_config, train

    cfg = load_config(CONF / "interact_nav.yaml", TINY + ["train.frames=64", "train.eval_every=0",
                                                         f"run_dir={tmp_path}"])
    env = build_env(cfg, num_envs=2, seed=0, exclude=TRAINING_EXCLUDE)
    try:
        check_env_specs(env)
        assert env.observation_spec[keys.RECURRENT_STATE].shape == (2, 1, 256)
    finally:
        env.close()
    run = train(cfg, progress=False)
    first = torch.load(run.latest, weights_only=False)
    assert first["frames"] == 64 and any("gru" in k for k in first["modules"]["trunk"])
    run = train(resume_config(run.root, ["train.frames=128"]), resume=run.root, progress=False)
    second = torch.load(run.latest, weights_only=False)
    assert second["frames"] == 128
    assert any(not torch.equal(first["modules"]["trunk"][k], second["modules"]["trunk"][k])
               for k in first["modules"]["trunk"])
    out = tmp_path / "gru.pt"
    export_policy(run.root, out)
    modules, pcfg = load_policy(out)
    assert modules.recurrent and pcfg.model.memory == "gru"
    env = build_env({"env": {"scenes": "tiny_kitchen", "max_steps": 8}}, num_envs=2, seed=3)
    try:
        pol = CheckpointPolicy(env, seed=0, path=out)
        td = env.reset()
        pol.reset()
        for _ in range(4):
            td.set(keys.ACTION, pol.act(td))
            td = env.step(td)["next"]
        assert pol.state.abs().sum() > 0  # the state is carried between steps
        pol.reset()
        assert pol.state.abs().sum() == 0
    finally:
        env.close()
    rrd = record_episode(out, "tiny_kitchen", tmp_path / "rec", steps=4, mesh_every=100)
    assert rrd.exists() and rrd.stat().st_size > 0
