"""ROS export round trips: a real tiny_kitchen episode, mapped in-process and exported as a ROS 1 bag,
a ROS 2 bag and panoptic_mapping's flat dataset, read back with rosbags / PIL and compared with the
env's frames and with the points the in-process mapper fused."""

from __future__ import annotations

import csv
import io

import numpy as np
import pytest
import torch
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

from imap import keys
from imap.io.ros import (EpisodeExporter, Label, RosExportConfig, check_output_path, labels_csv, quaternion_xyzw,
                         ros_intrinsics, rotation_from_quaternion)

STEPS = 12
RATE = 5.0
# the canonical ROS 1 md5sums of these message definitions (what rosbag play checks against)
ROS1_MD5 = {"sensor_msgs/msg/Image": "060021388200f6f0f447d0fcd9c64743",
            "sensor_msgs/msg/CameraInfo": "c9a58c1b0b154e0e6da7578cb991d214",
            "tf2_msgs/msg/TFMessage": "94810edda583a504dfda3829e70d7eec",
            "std_msgs/msg/String": "992ce8a1687cec8c8bd883ec73ca41d1",
            "sensor_msgs/msg/PointCloud2": "1158d486dd51d683ce2f1be655c3c181"}
TOPICS = {"/tf": "tf2_msgs/msg/TFMessage", "/camera/color/image_raw": "sensor_msgs/msg/Image",
          "/camera/color/camera_info": "sensor_msgs/msg/CameraInfo", "/camera/depth/image_raw": "sensor_msgs/msg/Image",
          "/camera/depth/camera_info": "sensor_msgs/msg/CameraInfo", "/camera/instance/image_raw": "sensor_msgs/msg/Image",
          "/camera/depth/points": "sensor_msgs/msg/PointCloud2", "/imap/labels": "std_msgs/msg/String"}


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    """One mapped and exported episode: the env's frames, the mapper's fused points, the export."""
    from imap.envs import KitchenEnv
    from imap.mapping.tracker import IdTracker
    from imap.transforms import PanopticMapping
    from imap.transforms.rosbag import RosbagRecorder, kitchen_labels

    out = tmp_path_factory.mktemp("ros") / "episode"
    fused = []  # per mapped frame: T_world_cam, pixel indices and their camera points, as the mapper had them
    orig = IdTracker.process

    def spy(self, frame, objects, submaps, index):
        data = orig(self, frame, objects, submaps, index)
        fused.append((frame.T_world_cam.copy(), data.pix.copy(), data.pts_cam.copy()))
        return data

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(IdTracker, "process", spy)
        base = KitchenEnv({"scenes": "tiny_kitchen", "max_steps": STEPS}, num_envs=1, seed=3)
        recorder = RosbagRecorder(out, {"rate_hz": RATE, "pointcloud": True}, single_episode=True)
        env = TransformedEnv(base, PanopticMapping())
        env.append_transform(recorder)
        try:
            torch.manual_seed(0)
            td = env.rollout(STEPS, break_when_any_done=True)
            labels = kitchen_labels(base.kitchens[0])
            paths = recorder.dump()
        finally:
            env.close()
    td = td[0]
    frames = [td[0]] + [td[i]["next"] for i in range(td.shape[0])]
    return {"out": out, "paths": paths, "frames": frames, "fused": fused, "labels": labels}


def _env_frame(f):
    return (f[keys.RGB].numpy().transpose(1, 2, 0), f[keys.DEPTH].numpy()[0], f[keys.INSTANCE].numpy()[0],
            f[keys.K].numpy().astype(np.float64), f[keys.T_WORLD_CAM].numpy().astype(np.float64))


def _sample_pixels(pix: np.ndarray, n: int = 6) -> np.ndarray:
    return pix[np.linspace(0, len(pix) - 1, min(n, len(pix))).astype(int)] if len(pix) else pix


def _check_against_mapper(fused, W: int, depth: np.ndarray, K_ros: np.ndarray, T: np.ndarray) -> int:
    """Back-project a handful of the pixels the mapper fused with the exported K and pose; returns how many."""
    T_mapper, pix, pts_cam = fused
    pick = _sample_pixels(np.arange(len(pix)))
    u, v = pix[pick] % W, pix[pick] // W
    z = depth[v, u].astype(np.float64)
    p = np.stack([(u - K_ros[0, 2]) / K_ros[0, 0] * z, (v - K_ros[1, 2]) / K_ros[1, 1] * z, z])
    ours = (T[:3, :3] @ p + T[:3, 3:]).T
    theirs = (T_mapper[:3, :3] @ pts_cam[:, pick].astype(np.float64) + T_mapper[:3, 3:]).T
    assert np.abs(ours - theirs).max() < 1e-3, np.abs(ours - theirs).max()
    return len(pick)


def test_episode_layout(episode):
    out = episode["out"]
    assert episode["paths"] == [out]
    assert sorted(p.name for p in out.iterdir()) == ["episode.bag", "episode_ros2", "export.json", "flat",
                                                     "labels.csv", "panoptic_mapping.yaml"]
    assert not list(out.parent.glob(".*partial*"))
    assert len(episode["frames"]) == STEPS + 1 == len(episode["fused"])
    assert (out / "labels.csv").read_text() == labels_csv(episode["labels"])


@pytest.mark.parametrize("bag", ["episode.bag", "episode_ros2"])
def test_bag_round_trip(episode, bag):
    from rosbags.highlevel import AnyReader

    path = episode["out"] / bag
    frames, fused = episode["frames"], episode["fused"]
    n = len(frames)
    with AnyReader([path]) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == TOPICS
        if bag.endswith(".bag"):
            for c in reader.connections:
                assert c.digest == ROS1_MD5[c.msgtype], c.topic
        counts = {t: i.msgcount for t, i in reader.topics.items()}
        assert counts == {t: (1 if t == "/imap/labels" else n) for t in TOPICS}
        msgs: dict[str, list] = {t: [] for t in TOPICS}
        for conn, stamp, raw in reader.messages():  # decode every message
            msgs[conn.topic].append((stamp, reader.deserialize(raw, conn.msgtype)))
    assert {t: len(m) for t, m in msgs.items()} == counts

    (stamp, labels_msg), = msgs["/imap/labels"]
    assert labels_msg.data == (episode["out"] / "labels.csv").read_text()
    checked = 0
    for i, f in enumerate(frames):
        rgb, depth, inst, K, T_env = _env_frame(f)
        H, W = depth.shape
        want = 1_000_000_000 + round(i * 1e9 / RATE)
        stamps = {t: msgs[t][i][0] for t in TOPICS if t != "/imap/labels"}
        assert set(stamps.values()) == {want}, stamps
        (_, tf), (_, color), (_, cinfo), (_, dimg), (_, dinfo), (_, iimg), (_, pc) = (
            msgs[t][i] for t in ("/tf", "/camera/color/image_raw", "/camera/color/camera_info",
                                 "/camera/depth/image_raw", "/camera/depth/camera_info",
                                 "/camera/instance/image_raw", "/camera/depth/points"))
        for m in (color, cinfo, dimg, dinfo, iimg, pc):
            assert m.header.frame_id == "camera_optical_frame"
            assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == want
        assert (color.encoding, dimg.encoding, iimg.encoding) == ("rgb8", "32FC1", "mono16")
        assert color.is_bigendian == dimg.is_bigendian == iimg.is_bigendian == 0
        np.testing.assert_array_equal(color.data.reshape(H, W, 3), rgb)
        np.testing.assert_array_equal(dimg.data.view("<f4").reshape(H, W), depth)
        np.testing.assert_array_equal(iimg.data.view("<u2").reshape(H, W), inst)  # ids = the env's instance image
        Kmsg = np.asarray(cinfo.K if hasattr(cinfo, "K") else cinfo.k).reshape(3, 3)
        np.testing.assert_array_equal(Kmsg, ros_intrinsics(K))
        assert (cinfo.width, cinfo.height, cinfo.distortion_model) == (W, H, "plumb_bob")
        (ts,) = tf.transforms
        assert (ts.header.frame_id, ts.child_frame_id) == ("world", "camera_optical_frame")
        q, t = ts.transform.rotation, ts.transform.translation
        T = np.eye(4)
        T[:3, :3] = rotation_from_quaternion([q.x, q.y, q.z, q.w])
        T[:3, 3] = [t.x, t.y, t.z]
        np.testing.assert_allclose(T, T_env, atol=1e-6)
        checked += _check_against_mapper(fused[i], W, dimg.data.view("<f4").reshape(H, W), Kmsg, T)
        # the point cloud: the depth>0 pixels in row-major order, x y z rgb in the camera frame
        assert [(fl.name, fl.offset, fl.datatype) for fl in pc.fields] == [("x", 0, 7), ("y", 4, 7), ("z", 8, 7),
                                                                          ("rgb", 12, 7)]
        rec = pc.data.view([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4")])
        valid = depth.reshape(-1) > 0
        assert pc.width == valid.sum() and pc.height == 1
        _, pix, pts_cam = fused[i]
        rank = np.cumsum(valid) - 1
        cloud = np.stack([rec["x"], rec["y"], rec["z"]])[:, rank[pix]]
        assert np.abs(cloud - pts_cam).max() < 1e-5  # camera frame, so the mapper's own pts_cam
        c = rgb.reshape(-1, 3)[valid].astype(np.uint32)
        np.testing.assert_array_equal(rec["rgb"], (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2])
    assert checked >= 3 * n


def test_flat_round_trip(episode):
    """Read the flat dataset the way panoptic_mapping's flat_data_player.py does (timestamps.csv, then
    per id: color PNG, depth TIFF via PIL, segmentation PNG channel 0, 16 numbers of pose)."""
    from PIL import Image

    out, frames, fused = episode["out"], episode["frames"], episode["fused"]
    flat = out / "flat"
    ids, times = [], []
    with open(flat / "timestamps.csv") as f:
        for row in csv.reader(f):
            if row[0] == "ImageID":
                continue
            ids.append(str(row[0]))
            times.append(float(row[1]) / 1e9)
    assert ids == [f"{i:06d}" for i in range(len(frames))]
    np.testing.assert_allclose(np.diff(times), 1.0 / RATE, atol=1e-9)
    assert len(list(flat.iterdir())) == 4 * len(frames) + 1

    cam = {}
    for line in (out / "panoptic_mapping.yaml").read_text().splitlines():
        if line.startswith("  ") and ":" in line:
            k, v = line.strip().split(":", 1)
            cam[k] = v.split("#")[0].strip()
    K_pm = np.array([[float(cam["fx"]), 0, float(cam["vx"])], [0, float(cam["fy"]), float(cam["vy"])], [0, 0, 1]])
    assert cam["type"] == "ground_truth" and cam["file_name"].strip('"') == str(out / "labels.csv")

    for i, f in enumerate(frames):
        rgb, depth, inst, K, T_env = _env_frame(f)
        H, W = depth.shape
        assert (int(cam["width"]), int(cam["height"])) == (W, H)
        np.testing.assert_array_equal(K_pm, ros_intrinsics(K))
        base = flat / ids[i]
        color = Image.open(f"{base}_color.png")
        assert color.mode == "RGB"
        np.testing.assert_array_equal(np.array(color), rgb)
        d = Image.open(f"{base}_depth.tiff")
        assert d.mode == "F"
        np.testing.assert_array_equal(np.array(d), depth)  # float32 metres, bit-exact
        seg = Image.open(f"{base}_segmentation.png")
        assert seg.mode == "L"  # 8-bit grey: cv2.imread's 3 channels are all the id, the player takes channel 0
        np.testing.assert_array_equal(np.array(seg.convert("RGB"))[:, :, 0], inst)
        pose = [float(x) for x in open(f"{base}_pose.txt").read().split()]
        T = np.array(pose).reshape(4, 4)
        np.testing.assert_allclose(T, T_env, atol=1e-7)
        _check_against_mapper(fused[i], W, np.array(d), K_pm, T)


def test_labels_from_ground_truth(episode):
    rows = list(csv.DictReader(io.StringIO((episode["out"] / "labels.csv").read_text())))
    assert list(rows[0]) == ["InstanceID", "ClassID", "PanopticID", "R", "G", "B", "Name", "Size", "Category", "Kind"]
    by_id = {int(r["InstanceID"]): r for r in rows}
    seen = set()
    for f in episode["frames"]:
        seen |= set(np.unique(f[keys.INSTANCE].numpy()).tolist()) - {0}
    assert seen and seen <= set(by_id)  # every id in the images has a label
    for lb in episode["labels"]:
        r = by_id[lb.id]
        assert (r["Name"], r["Category"], r["Kind"]) == (lb.name, lb.category, lb.kind)
        assert r["PanopticID"] == ("1" if lb.kind in ("object", "part") else "0")
    cats = sorted({lb.category for lb in episode["labels"]})
    assert all(cats[int(r["ClassID"])] == r["Category"] for r in rows)


# ---------------------------------------------------------------------------------- no ROS env needed
def test_quaternion_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        R = rotation_from_quaternion(q)
        q2 = quaternion_xyzw(R)
        np.testing.assert_allclose(rotation_from_quaternion(q2), R, atol=1e-12)
        np.testing.assert_allclose(q2, q if q[3] >= 0 else -q, atol=1e-12)
    np.testing.assert_allclose(quaternion_xyzw(np.diag([1.0, -1.0, -1.0])), [1, 0, 0, 0], atol=1e-12)  # w = 0


def _frame(H=20, W=30, ids=3):
    rng = np.random.default_rng(1)
    return (rng.integers(0, 255, (H, W, 3), dtype=np.uint8), rng.random((H, W), dtype=np.float32),
            rng.integers(0, ids, (H, W)).astype(np.int32), np.array([[20.0, 0, 15], [0, 20.0, 10], [0, 0, 1]]), np.eye(4))


LABELS = [Label(1, "box_0", "Box", "object"), Label(2, "room", "Room", "structure")]


def test_bad_inputs_one_line_errors(tmp_path):
    for bad in ({"formats": ["ros3"]}, {"formats": []}, {"rate_hz": 0}, {"rate_hz": float("nan")},
                {"camera_frame": "/cam"}, {"ros2_storage": "db3"}, {"namespace": "camera"}):
        with pytest.raises(ValueError) as err:
            RosExportConfig(**bad)
        assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match="cannot go into"):
        labels_csv([Label(1, "a,b", "Box", "object")])
    with pytest.raises(ValueError, match="exceed 255"):
        EpisodeExporter(tmp_path / "x", [Label(300, "big", "Box", "object")], {"formats": ["flat"]})
    EpisodeExporter(tmp_path / "y", [Label(300, "big", "Box", "object")], {"formats": ["ros1"]}).abort()
    rgb, depth, inst, K, T = _frame()
    ex = EpisodeExporter(tmp_path / "z", LABELS, {"formats": ["flat"]})
    with pytest.raises(ValueError, match="depth_m must be"):
        ex.write(0, rgb, depth.astype(np.float64), inst, K, T)
    with pytest.raises(ValueError, match="instance ids must be in 0..255"):
        ex.write(0, rgb, depth, inst + 300, K, T)
    ex.abort()
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # nothing left behind


def test_output_paths(tmp_path):
    rgb, depth, inst, K, T = _frame()
    (tmp_path / "file").write_text("x")
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    with pytest.raises(ValueError, match="is not a directory"):
        check_output_path(tmp_path / "file" / "ep")
    with pytest.raises(ValueError, match="already exists"):
        check_output_path(tmp_path / "mine")
    with pytest.raises(ValueError, match="not an imap ROS export"):
        check_output_path(tmp_path / "mine", overwrite=True)  # never deletes what it did not write
    # an export, then a refused second one, then a replacing one
    for overwrite, frames in ((False, 2), (True, 3)):
        with EpisodeExporter(tmp_path / "new" / "ep", LABELS, {"formats": ["ros1", "flat"]}, overwrite=overwrite) as ex:
            for s in range(frames):
                ex.write(s, rgb, depth, inst, K, T)
        with pytest.raises(ValueError, match="already exists"):
            EpisodeExporter(tmp_path / "new" / "ep", LABELS)
    assert len(list((tmp_path / "new" / "ep" / "flat").glob("*_pose.txt"))) == 3
    assert sorted(p.name for p in (tmp_path / "new").iterdir()) == ["ep"]  # no temporary directories left
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep"


def test_interrupted_export_leaves_nothing(tmp_path):
    rgb, depth, inst, K, T = _frame()
    with pytest.raises(KeyboardInterrupt):
        with EpisodeExporter(tmp_path / "ep", LABELS) as ex:
            ex.write(0, rgb, depth, inst, K, T)
            ex.write(1, rgb, depth, inst, K, T)
            raise KeyboardInterrupt
    ex = EpisodeExporter(tmp_path / "ep2", LABELS)
    ex.write(0, rgb, depth, inst, K, T)
    del ex  # forgotten without close(): garbage collection removes the partial directory
    import gc

    gc.collect()
    assert list(tmp_path.iterdir()) == []


def test_recorder_episodes_and_interrupt(tmp_path):
    """Episodes end at done (auto-reset starts the next), dump() finishes the open one; an exception
    mid-episode leaves no output; the recorder keeps the env's specs."""
    from imap.envs import KitchenEnv
    from imap.transforms.rosbag import RosbagRecorder

    base = KitchenEnv({"scenes": "tiny_kitchen", "max_steps": 3}, num_envs=1, seed=0)
    spec_env = TransformedEnv(base, RosbagRecorder(tmp_path / "specs", {"formats": ["flat"]}))
    check_env_specs(spec_env)
    spec_env.transform.close()
    rec = RosbagRecorder(tmp_path / "eps", {"formats": ["flat"]})
    env = TransformedEnv(base, rec)
    try:
        env.rollout(8, break_when_any_done=False)  # episodes of 3 steps: 4 + 4 frames done, 1 + 2 open
        paths = rec.dump()
        assert [p.name for p in paths] == ["env0_ep0000", "env0_ep0001", "env0_ep0002"]
        n = [len(list((p / "flat").glob("*_color.png"))) for p in paths]
        assert n == [4, 4, 3]

        calls = []

        def boom(tensordict):  # a TensorDict policy (TorchRL recognises the argument name)
            calls.append(1)
            if len(calls) == 3:
                raise KeyboardInterrupt
            return tensordict.set("action", base.action_spec.rand())

        with pytest.raises(KeyboardInterrupt):
            env.rollout(3, boom)
    finally:
        env.close()
    assert sorted(p.name for p in (tmp_path / "eps").iterdir()) == ["env0_ep0000", "env0_ep0001", "env0_ep0002"]


def test_cli_refuses_before_any_work(tmp_path, monkeypatch, capsys):
    import imap.rl.record
    from imap.cli import replay

    def no_work(*a, **k):
        raise AssertionError("the episode must not start")

    monkeypatch.setattr(imap.rl.record, "record_episode", no_work)
    (tmp_path / "taken").mkdir()
    (tmp_path / "afile").write_text("x")
    base = ["--checkpoint", "random", "--scene", "tiny_kitchen", "--steps", "3", "--out", str(tmp_path / "rrd")]
    for extra, msg in ((["--bag", str(tmp_path / "taken")], "already exists"),
                       (["--bag", str(tmp_path / "afile" / "b")], "is not a directory"),
                       (["--bag", str(tmp_path / "b"), "--bag-format", "ros1,bag"], "--bag-format"),
                       (["--bag", str(tmp_path / "b"), "--rate", "-1"], "--rate must be"),
                       (["--bag", str(tmp_path / "b"), "--ros2-storage", "db3"], "--ros2-storage")):
        with pytest.raises(SystemExit) as err:
            replay.main(base + extra)
        text = str(err.value.code)
        assert text.startswith("imap-replay: ") and msg in text and "\n" not in text, text
    with pytest.raises(SystemExit, match="give --policy"):
        replay.main([str(tmp_path / "some.rrd"), "--bag", str(tmp_path / "b")])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "taken"]


@pytest.mark.parametrize("cfg", [{"formats": ["ros1"], "compress": True},
                                 {"formats": ["ros2"], "compress": True},
                                 {"formats": ["ros2"], "ros2_storage": "sqlite3"},
                                 {"formats": ["ros2"], "ros2_storage": "sqlite3", "compress": True}])
def test_bag_variants_round_trip(tmp_path, cfg):
    """Compressed bags and SQLite 3 storage decode to the frames written."""
    from rosbags.highlevel import AnyReader

    rgb, depth, inst, K, T = _frame(ids=400)
    with EpisodeExporter(tmp_path / "ep", LABELS, cfg) as ex:
        for s in range(3):
            ex.write(s, rgb, depth, inst + s, K, T)
    bag = tmp_path / "ep" / ("episode.bag" if cfg["formats"] == ["ros1"] else "episode_ros2")
    if cfg.get("ros2_storage") == "sqlite3":
        assert (bag / "episode_ros2.db3").is_file()
    n = 0
    with AnyReader([bag]) as reader:
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/camera/instance/image_raw":
                np.testing.assert_array_equal(msg.data.view("<u2").reshape(inst.shape), inst + n)
                n += 1
            elif conn.topic == "/camera/depth/image_raw":
                np.testing.assert_array_equal(msg.data.view("<f4").reshape(depth.shape), depth)
    assert n == 3


@pytest.mark.slow
def test_cli_bag_export(tmp_path):
    """imap-replay --bag end to end on a short tiny_kitchen episode (ROS 2 only, SQLite 3)."""
    from rosbags.highlevel import AnyReader

    from imap.cli import replay

    out = tmp_path / "bag"
    rc = replay.main(["--checkpoint", "random", "--scene", "tiny_kitchen", "--steps", "3", "--out", str(tmp_path / "rrd"),
                      "--bag", str(out), "--bag-format", "ros2", "--ros2-storage", "sqlite3", "--rate", "2"])
    assert rc == 0
    assert sorted(p.name for p in out.iterdir()) == ["episode_ros2", "export.json", "labels.csv",
                                                      "panoptic_mapping.yaml"]
    with AnyReader([out / "episode_ros2"]) as reader:
        stamps = sorted({s for c, s, _ in reader.messages() if c.topic == "/tf"})
    assert stamps == [1_000_000_000 + 500_000_000 * i for i in range(4)]
    assert (tmp_path / "rrd" / "env0_ep0000.rrd").is_file()
