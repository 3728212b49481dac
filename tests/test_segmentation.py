"""The mapper without ground-truth instances (issue 26, item 5): instances from an object and an edge
mask, segments tracked into lasting submaps, a real kitchen mapped from anonymous segments, the
segmentation network's model file, collection -> training -> evaluation, and an env built with
``mapping.segmentation: learned``."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from imap import keys
from imap.mapping import Frame, MappingConfig, ObjectState, PanopticMapper
from imap.mapping.segmented import SegmentingMapper, SegmentTracker, split_instances

K = np.array([[40.0, 0, 40], [0, 40.0, 40], [0, 0, 1]])
TINY = {"scenes": "tiny_kitchen", "max_steps": 30}


def test_split_instances_separates_touching_objects_by_edges_and_depth_jumps():
    z = np.full((20, 20), 2.0, np.float32)
    obj = np.zeros((20, 20), bool)
    obj[5:15, 2:10] = obj[5:15, 10:18] = True  # two boxes side by side, touching at column 10
    assert split_instances(obj, z).max() == 1  # one blob without edges or depth
    edge = np.zeros_like(obj)
    edge[5:15, 9:11] = True  # the rim between them
    lab = split_instances(obj, z, edge)
    assert lab.max() == 2 and lab[10, 5] != lab[10, 15] and (lab[obj] > 0).all()  # edges grown back
    z2 = z.copy()
    z2[:, 10:] = 1.5  # the right box in front: a depth jump, no edge needed
    lab = split_instances(obj, z2)
    assert lab.max() == 2 and lab[10, 5] != lab[10, 15]
    small = np.zeros_like(obj)
    small[0, 0:3] = True
    assert split_instances(small, z, min_pixels=4).max() == 0  # below min_pixels: dropped
    assert split_instances(obj, np.zeros_like(z)).max() == 0  # no depth: nothing
    with pytest.raises(ValueError, match="must be one"):
        split_instances(obj, z[:10])


def _plane_frame(offset_px: int = 0):
    """A wall 2 m ahead with two squares 0.5 m in front of it; the camera moved sideways by ``offset_px``."""
    depth = np.full((80, 80), 2.0, np.float32)
    seg = np.zeros((80, 80), np.int32)
    for lab, c0 in ((1, 20), (2, 50)):
        c = c0 - offset_px
        depth[30:45, c:c + 12] = 1.5
        seg[30:45, c:c + 12] = lab
    return seg, depth


def test_the_tracker_keeps_ids_across_frames_and_labels():
    tr = SegmentTracker(first_id=100)
    seg, depth = _plane_frame()
    valid = depth > 0
    ids0 = tr.track(seg, depth, K, np.eye(4), 0, valid)
    a, b = int(ids0[35, 25]), int(ids0[35, 55])
    assert {a, b} == {101, 102} and ids0[5, 5] == 100  # background id outside the segments
    # the camera moves 3 cm right (1.5 m away: 0.8 px per cm), the labels are swapped: same ids
    T = np.eye(4)
    T[0, 3] = 0.03 * 1.5 / 1.5
    seg1, depth1 = _plane_frame(offset_px=1)
    seg1 = np.where(seg1 == 1, 2, np.where(seg1 == 2, 1, 0))
    ids1 = tr.track(seg1, depth1, K, T, 1, depth1 > 0)
    assert int(ids1[35, 24]) == a and int(ids1[35, 54]) == b
    # a new object elsewhere gets a new id; the two known ones, not in view, keep theirs
    seg2 = np.zeros((80, 80), np.int32)
    seg2[60:70, 5:15] = 1
    depth2 = np.full((80, 80), 1.0, np.float32)  # the wall now in front of where they were: they are hidden
    ids2 = tr.track(seg2, depth2, K, np.eye(4), 2, depth2 > 0)
    assert int(ids2[65, 10]) == 103 and set(tr.tracks) == {101, 102, 103}


@pytest.mark.slow
def test_a_kitchen_mapped_from_anonymous_segments_matches_the_ground_truth_map():
    """The segmenting mapper fed the simulator's own masks, renumbered at random in every frame (as a
    network's would be), maps each object as the ground-truth mapper in the world frame does."""
    from imap.envs import KitchenEnv
    from imap.mapping.metrics import evaluate_object
    from imap.transforms.mapping import KIND

    env = KitchenEnv(TINY, num_envs=1, seed=3)
    cfg = MappingConfig(frame="world", free_space_voxel_size=0)
    gt_mapper, seg_mapper = PanopticMapper(cfg), SegmentingMapper(cfg, first_id=env.cfg.max_ids)
    rng = np.random.default_rng(0)
    try:
        td = env.reset()
        kitchen = env.kitchens[0]
        kinds = {f.id: KIND[f.kind] for f in kitchen.infos[1:]}
        objects = np.array([f.id for f in kitchen.infos[1:] if f.kind == "object"])
        for t in range(30):
            inst = td[keys.INSTANCE][0, 0].numpy()
            T_obj = td[keys.T_WORLD_OBJ][0].numpy().astype(np.float64)
            states = {i: ObjectState(T_obj[i], k) for i, k in kinds.items()}
            frame = Frame(td[keys.RGB][0].numpy().transpose(1, 2, 0).copy(), td[keys.DEPTH][0, 0].numpy(), inst,
                          td[keys.K][0].numpy().astype(np.float64), td[keys.T_WORLD_CAM][0].numpy().astype(np.float64))
            perm = np.zeros(max(int(inst.max()), int(objects.max())) + 1, np.int32)
            perm[objects] = rng.permutation(len(objects)) + 1  # anonymous labels, new in every frame
            seg = np.where(np.isin(inst, objects), perm[inst], 0)
            gt_mapper.integrate(frame, states)
            seg_mapper.integrate(frame, states, seg)
            action = torch.tensor([env.actions.index("rotate_left" if t % 6 else "move_ahead")])
            td = env.step(td.set(keys.ACTION, action))["next"]
        view = seg_mapper.scored()
        seen = [i for i in objects.tolist() if gt_mapper.observed_voxels(int(i)) > 0]
        assert len(seen) >= 2
        for i in seen:
            info = kitchen.info(int(i))
            g = evaluate_object(gt_mapper, int(i), info.mesh_vertices, info.mesh_triangles, info.T_world_obj)
            s = evaluate_object(view, int(i), info.mesh_vertices, info.mesh_triangles, info.T_world_obj)
            assert s["completeness"] == pytest.approx(g["completeness"], abs=0.1), i
            assert view.split[int(i)] == 1  # one submap per object: the tracker kept its id
    finally:
        env.close()


def test_the_segmentation_model_file(tmp_path):
    from imap.models.segmentation import CHANNELS, TRAIN_COMMAND, Segmenter, load_segmentation_model, save_segmentation_model
    from imap.models.unet import UNet

    torch.manual_seed(0)
    net = UNet(CHANNELS).eval()
    path = save_segmentation_model(tmp_path / "s.pt", net, {"object": 0.5, "edge": 0.5}, {"samples": 1})
    back, thr, _ = load_segmentation_model(path)
    labels = Segmenter(back, thr)(torch.zeros(2, 3, 80, 80, dtype=torch.uint8), torch.ones(2, 1, 80, 80))
    assert labels.shape == (2, 80, 80) and labels.dtype == np.int32
    with pytest.raises(ValueError, match="segmentation model predicts"):
        save_segmentation_model(tmp_path / "a.pt", UNet(("take", "put")), {}, {})
    from imap.models.affordance import save_affordance_model

    other = save_affordance_model(tmp_path / "aff.pt", UNet(), {"take": 0.5, "put": 0.5}, {})
    cut = tmp_path / "cut.pt"
    cut.write_bytes(path.read_bytes()[:500])
    for bad, why in ((tmp_path / "no.pt", "no segmentation model at"), (cut, "not a readable segmentation model"),
                     (other, "not an imap segmentation model")):
        with pytest.raises(ValueError, match=why) as err:
            load_segmentation_model(bad)
        assert TRAIN_COMMAND in str(err.value) and "\n" not in str(err.value)


@pytest.mark.slow
def test_collect_train_evaluate_and_an_env_that_maps_learned_segments(tmp_path):
    from torchrl.envs.utils import check_env_specs

    from imap.config import ConfigError, load_config
    from imap.factory import build_env
    from imap.rl.checks import preflight
    from imap.rl.segmentation import collect, evaluate_model, load_frames, train_model
    from imap.transforms import PanopticMapping
    from imap.transforms.segmentation import LearnedSegments
    from imap.factory import find_transform

    data = collect(tmp_path / "data", scenes="tiny_kitchen", samples=40, envs=2, shard=20, progress=False, max_steps=20)
    collect(data, scenes="tiny_kitchen", samples=60, envs=2, shard=20, progress=False, max_steps=20)  # resumed
    d = load_frames(data)
    assert len(d["rgb"]) == 60 and d["object"].any() and (d["edge"] <= d["object"]).all()
    model = train_model(data, tmp_path / "s.pt", epochs=1, batch=16, progress=False)
    res = evaluate_model(model, data)
    assert set(res["channels"]) == {"object", "edge"} and 0 <= res["channels"]["object"]["iou"] <= 1
    assert res["instances"]["objects"] > 0 and 0 <= res["instances"]["found_fraction"] <= 1

    mapping = {"enabled": True, "completeness_every": 5, "segmentation": "learned", "segmentation_model": str(model),
               "mapper": {"frame": "world"}}
    env = build_env({"env": TINY, "mapping": mapping}, num_envs=2, seed=0)
    try:
        check_env_specs(env)
        td = env.rollout(6)
        assert td["next", keys.SEGMENTS].shape == (2, 6, 1, 80, 80)
        assert find_transform(env, PanopticMapping).segmented
        assert td["next", keys.OBSERVED_VOXELS].shape[-1] == env.base_env.cfg.max_ids
    finally:
        env.close()
    # mapping.segmentation_runtime: onnxruntime segments these frames as PyTorch does
    from imap.models.segmentation import Segmenter, load_segmentation_model
    from imap.models.unet import OnnxRuntimeUNet, inference_net

    net, thresholds, _ = load_segmentation_model(model)
    rgb, depth = td["next", keys.RGB].flatten(0, 1), td["next", keys.DEPTH].flatten(0, 1)
    with torch.inference_mode():
        want = Segmenter(net, thresholds)(rgb, depth)
    got = Segmenter(inference_net(net, "onnxruntime"), thresholds)(rgb, depth)
    assert got.shape == want.shape and float((got == want).mean()) > 0.999
    ort_env = build_env({"env": TINY, "mapping": {**mapping, "segmentation_runtime": "onnxruntime"}}, num_envs=1, seed=0)
    try:
        assert isinstance(find_transform(ort_env, LearnedSegments).segmenter.net, OnnxRuntimeUNet)
    finally:
        ort_env.close()
    # the object frame, a missing model: one line before any kitchen, from build_env and the trainer's checks
    with pytest.raises(ValueError, match="needs mapping.mapper.frame: world"):
        build_env({"env": TINY, "mapping": {**mapping, "mapper": {"frame": "object"}}}, num_envs=1, seed=0)
    with pytest.raises(ValueError, match="no segmentation model at .*python -m imap.rl.segmentation collect"):
        build_env({"env": TINY, "mapping": {**mapping, "segmentation_model": str(tmp_path / "no.pt")}}, num_envs=1, seed=0)
    cfg = load_config("conf/nav.yaml", ["mapping.segmentation=learned", "mapping.mapper.frame=world",
                                        f"mapping.segmentation_model={tmp_path}/no.pt"])
    with pytest.raises(ConfigError, match="mapping.segmentation: learned: no segmentation model"):
        preflight(cfg)
    with pytest.raises(ConfigError, match="segmentation"):
        load_config("conf/nav.yaml", ["mapping.segmentation=sam"])
    with pytest.raises(ConfigError, match="segmentation_runtime"):
        load_config("conf/nav.yaml", ["mapping.segmentation_runtime=tvm"])


def test_the_comparison_pairs_objects_and_clusters_by_kitchen(tmp_path):
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("compare_segmentation", Path(__file__).parents[1] / "scripts" / "compare_segmentation.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    head = "policy,scene,episode,object,category,observed_voxels,completeness,accuracy,interacted\n"
    gt = [f"p,k{k},0,o{o},Cup,10,{0.5 + 0.1 * k},1.0,False" for k in range(3) for o in range(2)]
    learned = [f"p,k{k},0,o{o},Cup,{0 if (k, o) == (0, 0) else 10},{0.4 + 0.1 * k},0.9,False" for k in range(3) for o in range(2)]
    for name, rows in (("gt", gt), ("learned", learned)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "voxels_objects.csv").write_text(head + "\n".join(rows) + "\n")
    r = mod.compare(tmp_path / "gt", tmp_path / "learned")["p"]
    assert r["kitchens"] == 3 and r["objects"] == 6
    assert r["completeness_learned_minus_gt"]["mean"] == pytest.approx(-0.1)
    assert r["completeness_learned_minus_gt"]["clusters"] == 3
    assert r["accuracy_learned_minus_gt"]["mean"] == pytest.approx(-0.1)  # over the objects both maps hold
    assert r["mapped_by_gt_not_by_learned"] == pytest.approx(1 / 6)  # kitchen 0: 1 of 2; the others 0
    with pytest.raises(SystemExit, match="no voxels_objects.csv"):
        mod.compare(tmp_path, tmp_path / "learned")
