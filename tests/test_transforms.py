"""imap.transforms: the TorchRL transform contract (single / serial / parallel env, Compose, no env,
replay buffer, check_env_specs) and exact values, on the real tiny kitchen."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import (ActionMask, Compose, InitTracker, ParallelEnv, RewardSum, SerialEnv, StepCounter,
                          TransformedEnv)
from torchrl.envs.utils import check_env_specs, step_mdp

from imap import keys
from imap.envs import KitchenEnv, make_env
from imap.transforms import AffordanceObservation, CoverageMetrics, InteractionNavigationReward, make_transforms

TINY = {"scenes": "tiny_kitchen", "max_steps": 20}
H = W = 80


# ---------------------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def envs():
    """Base envs shared by the module (TransformedEnv does not close its base env when dropped)."""
    built = {
        "batched2": KitchenEnv(TINY, num_envs=2, seed=0),
        "single1": KitchenEnv(TINY, num_envs=1, seed=1),
        "unbatched": KitchenEnv(TINY, num_envs=None, seed=2),
    }
    yield built
    for e in built.values():
        e.close()


def _serial_outer(t):
    return TransformedEnv(SerialEnv(2, lambda: KitchenEnv(TINY, seed=3)), t)


def _serial_inner(make_t):
    return SerialEnv(2, lambda: TransformedEnv(KitchenEnv(TINY, seed=4), make_t()))


def _fake_obs(lead=(2, 3), A=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    rgb = torch.randint(0, 256, (*lead, 3, H, W), dtype=torch.uint8, generator=g)
    aff = torch.randint(0, 2, (*lead, A, H, W), dtype=torch.uint8, generator=g)
    return rgb, aff


def _aim_take(world) -> bool:
    """Teleport a world's agent to a pose from which some object is the take target (cf. test_world)."""
    k = world.kitchen
    cells = k.grid.reachable_cells
    for oid in (o.id for o in k.objects):
        target = k.info(oid).T_world_obj[:3, 3]
        centers = np.array([k.grid.cell_center(int(i), int(j)) for i, j in cells])
        for idx in np.argsort(np.hypot(centers[:, 0] - target[0], centers[:, 1] - target[1]))[:6]:
            for yaw in range(12):
                for pitch in range(-2, 5):
                    world.agent.x, world.agent.y = map(float, centers[idx])
                    world.agent.yaw_steps, world.agent.pitch_steps = yaw, pitch
                    world.observe()
                    if world.targets["take"] > 0:
                        return True
    return False


# ---------------------------------------------------------------------------------------------- contract
TRANSFORMS = {
    "observation": lambda: AffordanceObservation(),
    "observation_resized": lambda: AffordanceObservation(size=(40, 32), del_keys=True),
    "reward": lambda: InteractionNavigationReward(0.5, 2.0),
    "coverage": lambda: CoverageMetrics(),
    "compose": lambda: make_transforms({"alpha": 1.0, "beta": 0.2}, size=48, max_steps=10, masked_actions=True),
}
_OUT = {"observation": ((5, H, W), torch.float32), "observation_resized": ((5, 40, 32), torch.float32),
        "reward": None, "coverage": ((1,), torch.float32), "compose": ((5, 48, 48), torch.float32)}
_OUT_KEY = {"observation": keys.OBSERVATION, "observation_resized": keys.OBSERVATION,
            "coverage": keys.OBJECT_COVERAGE, "compose": keys.OBSERVATION}


@pytest.mark.parametrize("kind", ["batched2", "single1", "unbatched", "serial", "serial_inner"])
@pytest.mark.parametrize("name", list(TRANSFORMS))
def test_transform_in_env(envs, name, kind):
    make_t = TRANSFORMS[name]
    if kind == "serial":
        env = _serial_outer(make_t())
    elif kind == "serial_inner":
        if name == "compose":  # ActionMask has to mask the outermost action spec
            make_t = lambda: make_transforms(None, size=48, max_steps=10)  # noqa: E731
        env = _serial_inner(make_t)
    else:
        env = TransformedEnv(envs[kind], make_t())
    check_env_specs(env)
    td = env.rollout(4, break_when_any_done=False)
    lead = tuple(td.batch_size)
    assert lead[-1] == 4
    assert td["next", keys.REWARD].shape == (*lead, 1)
    if _OUT[name] is not None:
        shape, dtype = _OUT[name]
        for k in (_OUT_KEY[name], ("next", _OUT_KEY[name])):  # reset output too
            assert td[k].shape == (*lead, *shape) and td[k].dtype == dtype
    if name == "observation_resized":
        assert keys.RGB not in td.keys() and keys.AFFORDANCE not in td["next"].keys()
        assert keys.RGB not in env.observation_spec.keys()
    if name == "compose" and kind != "serial_inner":
        # ActionMask: random actions respect the mask
        allowed = td[keys.ACTION_MASK].gather(-1, td[keys.ACTION].unsqueeze(-1))
        assert allowed.all()
    if kind == "serial":
        env.close()


def test_unbatched_values_and_no_interaction():
    env = TransformedEnv(KitchenEnv({**TINY, "interaction": False}, num_envs=None, seed=0),
                         Compose(AffordanceObservation(size=40), InteractionNavigationReward(), CoverageMetrics()))
    check_env_specs(env)
    assert env.observation_spec[keys.OBSERVATION].shape == (3, 40, 40)  # A = 0: RGB only
    td = env.rollout(3)
    assert td["next", keys.OBSERVATION].shape == (3, 3, 40, 40)
    assert (td["next", keys.OBJECT_COVERAGE] == 0).all()
    env.base_env.close()


# ---------------------------------------------------------------------------------------------- observation
def test_observation_no_env_exact_values_and_order():
    rgb, aff = _fake_obs()
    td = TensorDict({keys.RGB: rgb, keys.AFFORDANCE: aff}, [2, 3])
    out = AffordanceObservation()(td)[keys.OBSERVATION]
    assert out.shape == (2, 3, 5, H, W) and out.dtype == torch.float32
    torch.testing.assert_close(out[..., :3, :, :], rgb.float() / 255, rtol=0, atol=0)
    torch.testing.assert_close(out[..., 3:, :, :], aff.float(), rtol=0, atol=0)  # 0/1, not /255
    assert set(out[..., 3:, :, :].unique().tolist()) == {0.0, 1.0}
    assert td[keys.RGB] is rgb  # inputs kept (del_keys=False) and untouched
    # unbatched, float rgb passes through unscaled, missing affordance -> RGB only
    one = AffordanceObservation()(TensorDict({keys.RGB: rgb[0, 0].float() / 255}, []))[keys.OBSERVATION]
    torch.testing.assert_close(one, out[0, 0, :3], rtol=0, atol=0)
    empty = TensorDict({keys.RGB: rgb, keys.AFFORDANCE: aff[..., :0, :, :]}, [2, 3])
    assert AffordanceObservation()(empty)[keys.OBSERVATION].shape == (2, 3, 3, H, W)
    with pytest.raises(KeyError):
        AffordanceObservation()(TensorDict({}, []))
    with pytest.raises(ValueError):
        AffordanceObservation(size=(0, 4))


@pytest.mark.parametrize("size", [(40, 40), (30, 50)])
def test_observation_resize_bilinear_rgb_nearest_masks(size):
    rgb, aff = _fake_obs(lead=(2,), A=4)
    # masks made of 2x2 blocks: a 2x downscale must pick them exactly
    aff = aff[..., ::2, ::2].repeat_interleave(2, -2).repeat_interleave(2, -1)
    td = TensorDict({keys.RGB: rgb, keys.AFFORDANCE: aff}, [2])
    out = AffordanceObservation(size=size)(td)[keys.OBSERVATION]
    assert out.shape == (2, 7, *size)
    ref_rgb = F.interpolate(rgb.float() / 255, size=size, mode="bilinear", align_corners=False, antialias=False)
    torch.testing.assert_close(out[:, :3], ref_rgb)
    masks = out[:, 3:]
    assert set(masks.unique().tolist()) <= {0.0, 1.0}
    if size == (40, 40):
        torch.testing.assert_close(masks, aff[..., ::2, ::2].float(), rtol=0, atol=0)


def test_observation_forward_on_rollout_next_and_channels_last():
    rgb, aff = _fake_obs(lead=(4,))
    td = TensorDict({keys.RGB: rgb, keys.AFFORDANCE: aff,
                     "next": {keys.RGB: rgb.flip(0), keys.AFFORDANCE: aff.flip(0)}}, [4])
    t = AffordanceObservation(channels_last=True)
    t(td)
    for sub, (r, a) in ((td, (rgb, aff)), (td["next"], (rgb.flip(0), aff.flip(0)))):
        obs = sub[keys.OBSERVATION]
        assert obs.is_contiguous(memory_format=torch.channels_last)
        torch.testing.assert_close(obs, torch.cat([r.float() / 255, a.float()], -3), rtol=0, atol=0)


def test_observation_reset_and_step_match_manual(envs):
    env = TransformedEnv(envs["batched2"], AffordanceObservation())
    td = env.reset()
    ref = torch.cat([td[keys.RGB].float() / 255, td[keys.AFFORDANCE].float()], -3)
    torch.testing.assert_close(td[keys.OBSERVATION], ref, rtol=0, atol=0)
    td = env.rollout(3)
    ref = torch.cat([td["next", keys.RGB].float() / 255, td["next", keys.AFFORDANCE].float()], -3)
    torch.testing.assert_close(td["next", keys.OBSERVATION], ref, rtol=0, atol=0)


# ---------------------------------------------------------------------------------------------- reward
@pytest.mark.parametrize("alpha,beta", [(1.0, 0.2), (0.5, 2.0), (0.0, 1.0), (-1.0, 0.0), (3, 0)])
def test_reward_exact_no_env(alpha, beta):
    ni = torch.tensor([[0.0], [1.0], [2.0], [1.0]])
    nc = torch.tensor([[1.0], [0.0], [1.0], [1.0]])
    td = TensorDict({keys.NEW_INTERACTION: ni, keys.NEW_CELL: nc, keys.REWARD: torch.full((4, 1), 99.0),
                     "next": {keys.NEW_INTERACTION: nc, keys.NEW_CELL: ni}}, [4])
    InteractionNavigationReward(alpha, beta)(td)
    torch.testing.assert_close(td[keys.REWARD], alpha * ni + beta * nc)
    torch.testing.assert_close(td["next", keys.REWARD], alpha * nc + beta * ni)
    assert td[keys.REWARD].dtype == torch.float32


def test_reward_voxel_term_and_validation():
    td = TensorDict({keys.NEW_INTERACTION: torch.ones(2, 1), keys.NEW_CELL: torch.ones(2, 1),
                     "voxel_gain": torch.tensor([[10], [0]])}, [2])
    out = InteractionNavigationReward(1.0, 0.2, voxel_gain=0.5)(td.clone())
    torch.testing.assert_close(out[keys.REWARD], torch.tensor([[6.2], [1.2]]))
    out = InteractionNavigationReward(1.0, 0.2, voxel_gain=0.0)(td.clone())  # weight 0: key ignored
    torch.testing.assert_close(out[keys.REWARD], torch.tensor([[1.2], [1.2]]))
    with pytest.warns(UserWarning, match="voxel_gain"):
        out = InteractionNavigationReward(1.0, 0.2, voxel_gain=0.5)(td.exclude("voxel_gain"))
    torch.testing.assert_close(out[keys.REWARD], torch.tensor([[1.2], [1.2]]))
    for bad in (float("nan"), float("inf"), True, "1", None):
        with pytest.raises(ValueError):
            InteractionNavigationReward(alpha=bad)
        with pytest.raises(ValueError):
            InteractionNavigationReward(beta=bad)
        with pytest.raises(ValueError):
            InteractionNavigationReward(voxel_gain=bad)


@pytest.mark.parametrize("alpha,beta", [(1.0, 0.2), (0.5, 2.0), (2.0, 0.0)])
def test_reward_exact_in_env_with_a_take(envs, alpha, beta):
    base = envs["batched2"]
    env = TransformedEnv(base, Compose(InteractionNavigationReward(alpha, beta), CoverageMetrics()))
    assert env.reward_spec == base.reward_spec
    td = env.reset()
    assert _aim_take(base.worlds[0])  # the world's own state now makes "take" succeed
    assert base.worlds[0].observe()[keys.ACTION_MASK][base.actions.index("take")]
    td[keys.ACTION] = torch.tensor([base.actions.index("take"), base.actions.index("rotate_left")])
    nxt = env.step(td)["next"]
    assert nxt[keys.NEW_INTERACTION][0].item() == 1.0
    torch.testing.assert_close(nxt[keys.REWARD], alpha * nxt[keys.NEW_INTERACTION] + beta * nxt[keys.NEW_CELL])
    n_obj = nxt[keys.INTERACTABLE_OBJECTS][0].item()
    assert nxt[keys.OBJECT_COVERAGE][0].item() == pytest.approx(1.0 / n_obj) and n_obj > 0
    td = env.rollout(6)
    torch.testing.assert_close(td["next", keys.REWARD],
                               alpha * td["next", keys.NEW_INTERACTION] + beta * td["next", keys.NEW_CELL])


# ---------------------------------------------------------------------------------------------- coverage
def test_coverage_no_env_exact_and_zero_denominator():
    td = TensorDict({keys.INTERACTED_OBJECTS: torch.tensor([[1], [0], [3]]),
                     keys.INTERACTABLE_OBJECTS: torch.tensor([[4], [0], [3]]),
                     keys.VISITED_CELLS: torch.tensor([[8], [1], [0]]),
                     keys.REACHABLE_CELLS: torch.tensor([[64], [10], [0]])}, [3])
    out = CoverageMetrics()(td)
    assert out[keys.OBJECT_COVERAGE].dtype == torch.float32
    torch.testing.assert_close(out[keys.OBJECT_COVERAGE], torch.tensor([[0.25], [0.0], [1.0]]))
    torch.testing.assert_close(out[keys.POSITION_COVERAGE], torch.tensor([[0.125], [0.1], [0.0]]))


def _check_coverage(sub):
    def ratio(num, den):  # some tiny-kitchen episodes have no interactable object: OC = 0 there
        num, den = sub[num].float(), sub[den].float()
        return torch.where(den > 0, num / den, torch.zeros_like(num))

    torch.testing.assert_close(sub[keys.OBJECT_COVERAGE], ratio(keys.INTERACTED_OBJECTS, keys.INTERACTABLE_OBJECTS))
    torch.testing.assert_close(sub[keys.POSITION_COVERAGE], ratio(keys.VISITED_CELLS, keys.REACHABLE_CELLS))


def test_coverage_across_rollout_episode_end_and_partial_reset(envs):
    base = envs["batched2"]
    env = TransformedEnv(base, CoverageMetrics())
    td = env.rollout(25, break_when_any_done=False)  # crosses the 20-step episode end
    _check_coverage(td)
    _check_coverage(td["next"])
    done = td["next", keys.DONE].squeeze(-1)
    assert done[:, 19].all() and not done[:, :19].any()
    pc = td["next", keys.POSITION_COVERAGE]
    assert (pc[:, 1:20] >= pc[:, :19]).all()  # cumulative within an episode
    # the step after the episode end starts from the reset counters
    reach = td[keys.REACHABLE_CELLS][:, 20].float()
    torch.testing.assert_close(td[keys.POSITION_COVERAGE][:, 20], 1.0 / reach)
    assert (td[keys.OBJECT_COVERAGE][:, 20] == 0).all()
    # the counters are the worlds' own
    last = td["next"][:, -1]
    for i, w in enumerate(base.worlds):
        assert last[keys.POSITION_COVERAGE][i].item() == pytest.approx(w.visited.sum() / len(w.visited))
    # partial reset: env 0 starts over, env 1 keeps its coverage. TorchRL takes the entries of the
    # envs that are not reset from the input, so pass the current state (as rollouts do)
    before = last[keys.POSITION_COVERAGE].clone()
    state = step_mdp(td[:, -1])
    state["_reset"] = torch.tensor([[True], [False]])
    out = env.reset(state)
    _check_coverage(out)
    torch.testing.assert_close(out[keys.POSITION_COVERAGE][0], 1.0 / out[keys.REACHABLE_CELLS][0].float())
    torch.testing.assert_close(out[keys.POSITION_COVERAGE][1], before[1])


# ---------------------------------------------------------------------------------------------- make_transforms
def test_make_transforms_contents_and_episode_reward(envs):
    types = [type(t) for t in make_transforms(None)]
    assert types == [InitTracker, AffordanceObservation, InteractionNavigationReward, CoverageMetrics, RewardSum]
    types = [type(t) for t in make_transforms({"beta": 0.5}, max_steps=5, masked_actions=True)]
    assert types[1] is StepCounter and types[-1] is ActionMask
    with pytest.raises(ValueError, match="unknown reward"):
        make_transforms({"gamma": 1.0})
    with pytest.raises(ValueError):
        make_transforms(None, max_steps=0)
    env = TransformedEnv(envs["batched2"], make_transforms({"alpha": 1.0, "beta": 0.5}, max_steps=5))
    td = env.rollout(12, break_when_any_done=False)
    steps = td["next", "step_count"].squeeze(-1)
    assert steps[0].tolist() == [1, 2, 3, 4, 5] * 2 + [1, 2]
    r, ep = td["next", keys.REWARD], td["next", "episode_reward"]
    torch.testing.assert_close(ep[:, :5], r[:, :5].cumsum(1))
    torch.testing.assert_close(ep[:, 5:10], r[:, 5:10].cumsum(1))


def test_replay_buffer_transform(envs):
    td = TransformedEnv(envs["batched2"], StepCounter()).rollout(4).reshape(-1)
    rb = ReplayBuffer(storage=LazyTensorStorage(16), batch_size=5,
                      transform=Compose(AffordanceObservation(size=40), InteractionNavigationReward(2.0, 0.0),
                                        CoverageMetrics()))
    rb.extend(td)
    s = rb.sample()
    assert s["next", keys.OBSERVATION].shape == (5, 5, 40, 40) and s[keys.OBSERVATION].shape == (5, 5, 40, 40)
    torch.testing.assert_close(s["next", keys.REWARD], 2.0 * s["next", keys.NEW_INTERACTION])
    _check_coverage(s["next"])


def test_docs_example_runs():
    doc = (Path(__file__).parents[1] / "docs" / "transforms.md").read_text()
    snippet = re.search(r"```python\n(.*?)```", doc, re.S).group(1)
    scope: dict = {}
    exec(compile(snippet, "docs/transforms.md", "exec"), scope)
    env = scope["env"]
    check_env_specs(env)
    assert env.rollout(2)["next", keys.OBSERVATION].shape == (2, 2, 5, H, W)
    env.close()


@pytest.mark.slow
def _mapping_worker():
    """A worker's env as the collector's workers hold it: the kitchen with the mapper and the quality
    map in the worker process (module level: a spawned worker imports it)."""
    from imap.transforms import MapCompleteness, PanopticMapping
    from imap.transforms.quality_map import QualityMap

    mapping = PanopticMapping()
    return TransformedEnv(make_env(TINY), Compose(mapping, MapCompleteness(mapping, 2), QualityMap({"crop_size": 32})))


def test_parallel_env_maps_in_the_workers_under_the_full_compose():
    """One ParallelEnv for what four tests checked each with their own spawned workers (~30 s each):
    specs, the mapper's and the quality map's outputs from the workers, and the chain on top."""
    from imap.keys import MAP_OBSERVED_VOXELS, QUALITY_MAP

    par = ParallelEnv(2, _mapping_worker, mp_start_method="spawn")
    env = TransformedEnv(par, make_transforms({"alpha": 1.0, "beta": 0.2}, size=40, masked_actions=True))
    try:
        check_env_specs(env)
        td = env.rollout(5, break_when_any_done=False)
        assert td.batch_size == (2, 1, 5)  # two workers, each a batch of one kitchen
        assert td["next", keys.OBSERVATION].shape == (2, 1, 5, 5, 40, 40)
        assert td[keys.ACTION_MASK].gather(-1, td[keys.ACTION].unsqueeze(-1)).all()
        _check_coverage(td["next"])
        torch.testing.assert_close(td["next", "episode_reward"], td["next", keys.REWARD].cumsum(-2))
        seen = td["next", MAP_OBSERVED_VOXELS]
        assert seen.shape == (2, 1, 5, 1) and (seen[:, :, 1:] >= seen[:, :, :-1]).all() and (seen[..., -1, :] > 0).all()
        q = td["next", QUALITY_MAP]
        assert q.shape[:3] == (2, 1, 5) and q.shape[-2:] == (32, 32) and (q[..., 0, :, :].flatten(-2).sum(-1) > 0).all()
    finally:
        env.close()
