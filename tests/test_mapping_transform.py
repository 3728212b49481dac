"""PanopticMapping as a transform on real KitchenEnv frames."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs import Compose, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from imap.envs import KitchenEnv
from imap.transforms import InteractionNavigationReward, MapCompleteness, PanopticMapping
from imap.keys import COMPLETENESS, MAP_OBSERVED_VOXELS, OBSERVED_VOXELS, VOXEL_GAIN

TINY = {"scenes": "tiny_kitchen", "max_steps": 30}


def _make(**kw):
    return TransformedEnv(KitchenEnv(TINY, num_envs=None, seed=3), PanopticMapping(**kw))


@pytest.fixture(scope="module")
def env2():
    mapping = PanopticMapping()
    env = TransformedEnv(KitchenEnv(TINY, num_envs=2, seed=0), Compose(mapping, MapCompleteness(mapping, 4)))
    yield env
    env.close()


def _look_around(td):
    """Look down twice, then turn: the agent sees the counters and the table."""
    t = int(td.get("step_i", torch.zeros(())).max()) if "step_i" in td.keys() else 0
    td["action"] = torch.full(td.batch_size, 4 if t < 2 else 1, dtype=torch.int64)
    td["step_i"] = torch.full(td.batch_size, t + 1)
    return td


def test_specs_and_keys(env2):
    check_env_specs(env2)
    td = env2.rollout(12, _look_around)
    nxt = td["next"]
    assert nxt[OBSERVED_VOXELS].shape == (2, 12, env2.base_env.cfg.max_ids)
    gain, total = nxt[VOXEL_GAIN][..., 0], nxt[MAP_OBSERVED_VOXELS][..., 0]
    assert (gain >= 0).all() and (total[:, 1:] >= total[:, :-1]).all()  # never decreases in an episode
    # the total is the sum of the per-object counts of objects and parts
    k = env2.base_env.kitchens[0]
    ids = [i.id for i in k.infos[1:] if i.kind in ("object", "part")]
    assert int(nxt[OBSERVED_VOXELS][0, -1, ids].sum()) == int(total[0, -1])
    # gains add up to the total (the reset frame's voxels are in the reset observation)
    first = td[MAP_OBSERVED_VOXELS][:, 0, 0]
    assert torch.equal(first + gain.sum(-1).long(), total[:, -1])
    # completeness is evaluated at steps 4, 8, 12 for every object with observed voxels
    comp, obs = nxt[COMPLETENESS][:, -1], nxt[OBSERVED_VOXELS][:, -1]
    objects = [i.id for i in k.infos[1:] if i.kind == "object"]
    assert obs[:, objects].sum() > 0, "the agent saw no object"
    for e in range(2):
        for oid in objects:
            if obs[e, oid] > 0:
                assert 0.0 < float(comp[e, oid]) <= 1.0


def test_reset_clears_the_map(env2):
    td = env2.rollout(8, _look_around)  # looks at the counters: both maps hold object or part voxels
    assert (td["next", MAP_OBSERVED_VOXELS][:, -1, 0] > 0).all()
    assert env2.transform[0].mappers[0].frame_index > 1
    out = env2.reset()
    mapper = env2.transform[0].mappers[0]
    assert mapper.frame_index == 1  # only the reset frame is in the new map
    assert int(out[MAP_OBSERVED_VOXELS][0, 0]) == sum(
        mapper.observed_voxels(i.id) for i in env2.base_env.kitchens[0].infos[1:] if i.kind in ("object", "part"))


def test_partial_reset_maps_only_the_reset_env(env2):
    td = env2.rollout(5, _look_around, auto_reset=False, tensordict=env2.reset())
    m0, m1 = env2.transform[0].mappers
    before = (m0.frame_index, m1.frame_index)
    voxels1 = int(td["next", MAP_OBSERVED_VOXELS][1, -1, 0])
    out = env2.reset(td[:, -1]["next"].clone().set("_reset", torch.tensor([[True], [False]])))
    assert m0.frame_index == 1  # a new map with the reset frame
    assert m1.frame_index == before[1], "the env that was not reset had its last frame fused again"
    assert int(out[MAP_OBSERVED_VOXELS][1, 0]) == voxels1  # and keeps its outputs


def test_voxel_gain_reward():
    env = TransformedEnv(KitchenEnv(TINY, num_envs=None, seed=1),
                         PanopticMapping()).append_transform(InteractionNavigationReward(0.0, 0.0, voxel_gain=0.5))
    td = env.rollout(10)
    torch.testing.assert_close(td["next", "reward"], 0.5 * td["next", VOXEL_GAIN])
    env.close()


def test_object_voxel_gain_counts_movable_objects_only():
    """object_voxel_gain is the step's increase of the movable objects' observed voxels (furniture
    parts left out), and the reward weights it when reward.voxel_key says so."""
    from imap.keys import OBJECT_VOXEL_GAIN, OBSERVED_VOXELS

    env = TransformedEnv(KitchenEnv(TINY, num_envs=None, seed=1), PanopticMapping()).append_transform(
        InteractionNavigationReward(0.0, 0.0, voxel_gain=0.5, voxel_key=OBJECT_VOXEL_GAIN))
    td = env.rollout(12)
    objects = [i.id for i in env.base_env.kitchens[0].infos[1:] if i.kind == "object"]
    seen = td["next", OBSERVED_VOXELS][:, objects].sum(-1).to(torch.float32)
    want = torch.diff(seen, prepend=td[OBSERVED_VOXELS][:1, objects].sum(-1).to(torch.float32))
    torch.testing.assert_close(td["next", OBJECT_VOXEL_GAIN].squeeze(-1), want)
    torch.testing.assert_close(td["next", "reward"], 0.5 * td["next", OBJECT_VOXEL_GAIN])
    assert float(td["next", OBJECT_VOXEL_GAIN].sum()) > 0
    assert (td["next", OBJECT_VOXEL_GAIN] <= td["next", VOXEL_GAIN]).all()
    env.close()


def test_serial_env_keeps_one_mapper_per_worker():
    env = SerialEnv(2, _make)
    check_env_specs(env)
    td = env.rollout(5)
    assert td["next", VOXEL_GAIN].shape == (2, 5, 1)
    env.close()


def test_recording_and_ply_export(tmp_path):
    from imap.io.rerun import summarize_rrd

    from imap.transforms import MapRecording

    mapping = PanopticMapping()
    env = TransformedEnv(KitchenEnv(TINY, num_envs=None, seed=3),
                         Compose(mapping, MapRecording(mapping, None, tmp_path / "maps", mesh_every=4)))
    env.rollout(9)
    paths = env.transform[-1].close_recordings()
    assert paths and paths[-1].exists()
    summary = summarize_rrd(paths[-1])
    names = {n.lstrip("/") for n in summary["entities"]}
    assert {"world/camera", "world/camera/rgb", "world/camera/depth", "world/camera/instance",
            "world/trajectory"} <= names
    assert any(n.startswith("world/objects/") for n in names)
    infos = {i.name for i in env.base_env.kitchens[0].infos[1:]}
    drawn = {n.split("/")[2] for n in names if n.startswith(("world/objects/", "world/background/"))}
    assert drawn and drawn <= {n.replace("/", ".") for n in infos}  # entities are named, not numbered
    assert any(n.startswith("world/background/") for n in names)  # the room and furniture are meshed
    plys = mapping.export_ply(tmp_path / "ply")
    assert plys and all(p.suffix == ".ply" and p.stat().st_size > 0 for p in plys)
    env.close()


def test_map_recording_finishes_each_episode_at_its_done_step(tmp_path):
    """Issue 25: recording is a sink after the mapping. Two kitchens of 4-step episodes rolled out for
    10 steps with resets between episodes: every episode that ended is a complete file of its own
    steps, holding its final meshes; the unfinished ones are finished by close_recordings."""
    from imap.factory import build_env, find_transform
    from imap.io.rerun import summarize_rrd
    from imap.transforms import MapRecording

    env = build_env({"env": {"scenes": "tiny_kitchen", "max_steps": 4}}, num_envs=2, seed=0,
                    mapping={"enabled": True, "completeness_every": 2}, record_dir=tmp_path / "rec")
    try:
        names = [type(t).__name__ for t in env.transform]
        assert names.index("MapRecording") > names.index("PanopticMapping")
        assert names.index("MapRecording") > names.index("CoverageMetrics")
        env.rollout(10, break_when_any_done=False)
        files = sorted(p.name for p in (tmp_path / "rec").glob("*.rrd"))
        assert files == [f"env{i}_ep000{k}.rrd" for i in (0, 1) for k in (0, 1, 2)], files
        closed = [p.name for p in sorted((tmp_path / "rec").glob("*.rrd")) if summarize_rrd(p)["complete"]]
        assert closed == ["env0_ep0000.rrd", "env0_ep0001.rrd", "env1_ep0000.rrd", "env1_ep0001.rrd"], closed
        last = find_transform(env, MapRecording).close_recordings()
        assert sorted(p.name for p in last) == ["env0_ep0002.rrd", "env1_ep0002.rrd"]
        for p in sorted((tmp_path / "rec").glob("*.rrd")):
            s = summarize_rrd(p)
            assert s["complete"], p
            ents = s["entities"]
            assert any(e.startswith("/world/background/") for e in ents), p  # only the final meshes (cadence 200)
            assert "/metrics/episode/OC" in ents and "/metrics/reward/episode" in ents
        assert summarize_rrd(tmp_path / "rec" / "env0_ep0000.rrd")["steps"] == (1, 5)  # reset frame + 4 steps
    finally:
        env.close()
    from imap.factory import TRAINING_EXCLUDE

    env = build_env({"env": {"scenes": "tiny_kitchen"}}, num_envs=1, seed=0, mapping={"enabled": True},
                    record_dir=tmp_path / "rec2", exclude=TRAINING_EXCLUDE)
    try:  # the recording reads the camera keys: it comes before the chain drops them
        names = [type(t).__name__ for t in env.transform]
        assert names.index("MapRecording") < names.index("ExcludeTransform"), names
    finally:
        env.close()


def test_reward_only_mapping_gives_the_same_gain():
    """Training maps with REWARD_ONLY (no background, free space, change detection or colour): the
    voxel gain and the object and part counts are those of the full mapper."""
    from imap.mapping import REWARD_ONLY

    out = {}
    for name, cfg in (("full", {}), ("reward", REWARD_ONLY)):
        env = TransformedEnv(KitchenEnv(TINY, num_envs=None, seed=3), PanopticMapping(cfg))
        td = env.rollout(12, _look_around)
        infos = env.base_env.kitchens[0].infos[1:]
        fg = [i.id for i in infos if i.kind in ("object", "part")]
        bg = [i.id for i in infos if i.kind not in ("object", "part")]
        out[name] = (td["next", VOXEL_GAIN], td["next", OBSERVED_VOXELS])
        env.close()
    (g_full, o_full), (g_r, o_r) = out["full"], out["reward"]
    assert torch.equal(g_full, g_r) and g_full.sum() > 0 and fg and bg
    assert torch.equal(o_full[..., fg], o_r[..., fg])
    assert o_full[..., bg].sum() > 0 and o_r[..., bg].sum() == 0  # the background is not mapped


def test_forward_on_stored_data_is_refused():
    t = PanopticMapping()
    for transform in (t, MapCompleteness(t, 2)):
        with pytest.raises(RuntimeError, match="TransformedEnv"):
            transform(__import__("tensordict").TensorDict({}, []))
    with pytest.raises(ValueError, match="completeness_every must be an integer >= 0"):
        MapCompleteness(t, -1)
    with pytest.raises(TypeError, match="needs the chain's PanopticMapping"):
        MapCompleteness(None, 2)


def test_bad_mapping_options():
    with pytest.raises(ValueError, match="unknown mapping option"):
        PanopticMapping({"voxel": 0.02})
    with pytest.raises(ValueError):
        PanopticMapping({"object_voxel_size": -1.0})


def test_replay_records_a_checkpoint_episode(tmp_path):
    from pathlib import Path

    from imap.cli.replay import main
    from imap.io.rerun import summarize_rrd
    from imap.config import load_config
    from imap.rl.trainer import RunPaths, Trainer, atomic_save

    conf = Path(__file__).resolve().parents[1] / "conf" / "interact_nav.yaml"
    cfg = load_config(conf, ["env.scenes=tiny_kitchen", "env.max_steps=12"])
    ckpt = tmp_path / "ckpt.pt"
    atomic_save(Trainer(cfg, RunPaths(tmp_path)).state(), ckpt)
    out = tmp_path / "rec"
    assert main(["--checkpoint", str(ckpt), "--scene", "tiny_kitchen", "--steps", "12", "--out", str(out),
                 "--check"]) == 0
    files = list(out.glob("*.rrd"))
    assert len(files) == 1
    summary = summarize_rrd(files[0])
    assert summary["steps"] is not None and summary["steps"][1] >= 12
    # a second recording does not replace the first
    assert main(["--checkpoint", str(ckpt), "--scene", "tiny_kitchen", "--steps", "6", "--out", str(out),
                 "--check"]) == 0
    assert sorted(p.name for p in out.glob("*.rrd")) == ["env0_ep0000-1.rrd", "env0_ep0000.rrd"]
    with pytest.raises(SystemExit, match="no such checkpoint"):
        main(["--checkpoint", str(tmp_path / "missing.pt"), "--scene", "tiny_kitchen", "--check"])
    with pytest.raises(SystemExit, match="unknown scene"):
        main(["--checkpoint", "random", "--scene", "nowhere", "--check"])
