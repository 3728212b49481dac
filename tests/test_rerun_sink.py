"""RerunSink (.rrd per episode, throttling) and imap-replay --check; recordings are read back with
rerun 0.41's ``rerun.chunk.RrdReader``. No viewer or server is ever started here."""

from __future__ import annotations

import io
import os
import subprocess
import time

import numpy as np
import pytest
import torch
from rerun.chunk import RrdReader

from imap.cli import replay
from imap.geometry import translation
from imap.cli.replay import find_latest, main
from imap.io import rerun as rs
from imap.io.rerun import summarize_rrd
from imap.io.rerun import RerunSink

H = W = 32
K = np.array([[30.0, 0, W / 2], [0, 30.0, H / 2], [0, 0, 1]], np.float32)


def box(half: float) -> tuple[np.ndarray, np.ndarray]:
    V = np.array([[x, y, z] for x in (-half, half) for y in (-half, half) for z in (-half, half)], np.float32)
    F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], np.int32)
    return V, F


def pose(x: float, y: float = 0.0, z: float = 0.0) -> np.ndarray:
    return translation(x, y, z)


def cam_pose(step: int) -> np.ndarray:
    # OpenCV camera looking along world +x (z forward), y down = world -z, x right = world -y
    T = np.eye(4)
    T[:3, :3] = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)
    T[:3, 3] = (0.1 * step, 0.0, 1.5)
    return T


def comp(summary: dict, entity: str, component: str) -> int:
    """Non-null rows of ``component`` (e.g. ``"Mesh3D:vertex_positions"``) at ``entity`` (0 if absent)."""
    return summary["entities"].get("/" + entity, {"components": {}})["components"].get(component, 0)


N_STEPS = 25
HELD = range(8, 16)  # steps at which object 2 is carried


def write_synthetic(directory, episode=3, **kw):
    rng = np.random.default_rng(0)
    sink = RerunSink(directory, image_every=3, mesh_every=5, trajectory_every=4, **kw)
    assert sink.begin_episode(episode) == directory / (f"{episode:04d}.rrd" if isinstance(episode, int) else f"{episode}.rrd")
    names = {1: "Apple_1", 2: "Mug_1"}
    for step in range(N_STEPS):
        rgb = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
        depth = rng.uniform(0.5, 3.0, (H, W)).astype(np.float32)
        depth[:4] = 0.0
        inst = np.zeros((H, W), np.int32)
        inst[5:15, 5:15] = 1
        inst[18:28, 10:20] = 2
        held = 2 if step in HELD else 0
        T_obj = {1: pose(2.0, 0.5, 0.8),
                 2: pose(0.1 * step + 0.4, 0.0, 1.3) if held else pose(1.6 if step >= HELD.stop else 2.0, -0.5, 0.8)}
        sink.log_step(step, rgb, depth, inst, K, cam_pose(step), held_object=held,
                      observed_voxels={1: 10 * step, 2: 5 * step}, object_names=names, T_world_obj=T_obj)
        V1, F1 = box(0.05 + 0.002 * step)  # object 1's submap grows: re-logged at every mesh log
        V2, F2 = box(0.04)  # object 2's never changes: logged once
        colors = np.full((8, 3), 200, np.uint8)
        sink.log_meshes(step, {1: (V1, F1, colors), 2: (V2, F2, None)}, T_obj, names=names)
    return sink, sink.end_episode()


def test_synthetic_recording_entities_and_throttling(tmp_path):
    sink, path = write_synthetic(tmp_path)
    assert path == tmp_path / "0003.rrd" and path.is_file() and not sink.active
    s = summarize_rrd(path)
    assert s["complete"]
    ents = set(s["entities"])
    apple, mug = sink.entity(1), sink.entity(2)
    assert (apple, mug) == ("world/objects/Apple_1", "world/objects/Mug_1")  # names, not ids
    expected = {rs.ENTITY_WORLD, rs.ENTITY_CAMERA, rs.ENTITY_RGB, rs.ENTITY_DEPTH, rs.ENTITY_INSTANCE,
                rs.ENTITY_TRAJECTORY, apple, mug, apple + "/label", rs.ENTITY_HELD,
                f"{rs.ENTITY_OBJECT_VOXELS}/Apple_1", f"{rs.ENTITY_OBJECT_VOXELS}/Mug_1",
                f"{rs.ENTITY_TOTAL_VOXELS}/objects", rs.ENTITY_HELD_ID, rs.ENTITY_EVENTS}
    assert {"/" + e for e in expected} <= ents, sorted(ents)
    assert s["steps"] == (0, N_STEPS - 1) and "step" in s["timelines"]
    assert len(s["recordings"]) == 1

    n_images = len(range(0, N_STEPS, 3))
    assert comp(s, rs.ENTITY_RGB, "EncodedImage:blob") == n_images == sink.counts["rgb"]
    assert comp(s, rs.ENTITY_DEPTH, "EncodedDepthImage:blob") == n_images  # 16-bit PNG by default
    assert comp(s, rs.ENTITY_INSTANCE, "SegmentationImage:buffer") == n_images
    assert comp(s, rs.ENTITY_CAMERA, "Transform3D:translation") == N_STEPS  # the pose is logged every step
    assert comp(s, rs.ENTITY_CAMERA, "Pinhole:image_from_camera") == 1  # K never changed
    mesh_steps = len(range(0, N_STEPS, 5))
    assert comp(s, apple, "Mesh3D:vertex_positions") == mesh_steps
    assert comp(s, mug, "Mesh3D:vertex_positions") == 1  # unchanged mesh is not re-logged
    assert sink.counts["mesh_logs"] == mesh_steps and sink.counts["mesh_unchanged"] == mesh_steps - 1
    # object 1 never moves; object 2 moves while carried and once when put down
    assert comp(s, apple, "Transform3D:translation") == 1
    assert comp(s, mug, "Transform3D:translation") == 1 + len(HELD) + 1
    assert comp(s, rs.ENTITY_HELD, "Points3D:positions") == len(HELD)
    assert comp(s, rs.ENTITY_EVENTS, "TextLog:text") == 2  # took, put down
    assert comp(s, rs.ENTITY_TRAJECTORY, "LineStrips3D:strips") == len(range(0, N_STEPS, 4))  # step 24 was the last
    # scalars: one column chunk per entity and flush, every step's value
    assert comp(s, f"{rs.ENTITY_OBJECT_VOXELS}/Mug_1", "Scalars:scalars") == N_STEPS
    assert comp(s, f"{rs.ENTITY_OBJECT_VOXELS}/Mug_1", "SeriesLines:names") == 1
    assert comp(s, rs.ENTITY_HELD_ID, "Scalars:scalars") == N_STEPS
    assert s["entities"]["/" + f"{rs.ENTITY_OBJECT_VOXELS}/Mug_1"]["rows"] <= N_STEPS + 1


def test_recorded_values_read_back(tmp_path):
    _, path = write_synthetic(tmp_path, episode="ep_a")
    assert path.name == "ep_a.rrd"
    reader = RrdReader(path)
    chunks = {}
    for ch in reader.stream():
        chunks.setdefault(ch.entity_path, []).append(ch.to_record_batch())
    rgb = [rb for rb in chunks["/" + rs.ENTITY_RGB] if "EncodedImage:media_type" in rb.schema.names][0]
    assert rgb.column("EncodedImage:media_type").to_pylist()[0] == ["image/jpeg"]
    assert rgb.column("step").to_pylist() == list(range(0, N_STEPS, 3))
    cam = [rb for rb in chunks["/" + rs.ENTITY_CAMERA] if "Transform3D:translation" in rb.schema.names][0]
    trans = np.array([v[0] for v in cam.column("Transform3D:translation").to_pylist()])
    np.testing.assert_allclose(trans, [cam_pose(i)[:3, 3] for i in range(N_STEPS)], atol=1e-6)
    depth = [rb for rb in chunks["/" + rs.ENTITY_DEPTH] if "EncodedDepthImage:meter" in rb.schema.names][0]
    assert depth.column("EncodedDepthImage:meter").to_pylist()[0] == [100.0]  # centimetres
    from PIL import Image  # the PNG holds the depth in centimetres, 16 bit

    png = Image.open(io.BytesIO(bytes(depth.column("EncodedDepthImage:blob").to_pylist()[0][0])))
    d = np.asarray(png)
    assert d.shape == (H, W) and d.dtype in (np.uint16, np.int32) and d[:4].max() == 0 and 50 <= d[4:].min()
    strips = [rb for rb in chunks["/" + rs.ENTITY_TRAJECTORY] if "LineStrips3D:strips" in rb.schema.names][0]
    last = strips.column("LineStrips3D:strips").to_pylist()[-1][0]
    assert len(last) == N_STEPS  # one point per step (the camera moved every step)
    vox = [rb for rb in chunks["/" + f"{rs.ENTITY_OBJECT_VOXELS}/Mug_1"] if "Scalars:scalars" in rb.schema.names]
    values = [v[0] for rb in vox for v in rb.column("Scalars:scalars").to_pylist()]
    assert values == [5.0 * i for i in range(N_STEPS)]


def test_cut_recording_reads_to_its_last_flush(tmp_path, capsys):
    """A recording whose process died (no footer, a message cut in half) reads up to its last flush."""
    sink = RerunSink(tmp_path, image_every=1, mesh_every=5, flush_every=10)
    sink.begin_episode("cut", names={1: "Apple_1"}, kinds={1: "object"})
    for step in range(35):
        sink.log_step(step, np.zeros((H, W, 3), np.uint8), np.ones((H, W), np.float32), np.ones((H, W), np.int32),
                      K, cam_pose(step), observed_voxels={1: step})
    full = tmp_path / "cut.rrd"
    data = full.read_bytes()  # what the killed process had written: flushed up to step 30, no footer
    sink.end_episode()
    cut = tmp_path / "died.rrd"
    cut.write_bytes(data + sink.file.read_bytes()[len(data):len(data) + 40])  # and half a message after it
    good, size, complete = rs.readable_prefix(cut)
    assert not complete and good == len(data) < size
    s = summarize_rrd(cut)
    assert not s["complete"] and s["steps"][1] == 30
    assert comp(s, f"{rs.ENTITY_OBJECT_VOXELS}/Apple_1", "Scalars:scalars") == 31  # steps 0..30: flushed after step 30
    assert main(["--check", str(cut)]) == 0
    assert "CUT SHORT" in capsys.readouterr().out
    assert summarize_rrd(full)["complete"] and summarize_rrd(full)["steps"][1] == 34
    (tmp_path / "fixed").mkdir()
    repaired = rs.repaired_copy(cut, tmp_path / "fixed")
    assert repaired.stat().st_size == good and cut.stat().st_size == size  # the original is untouched


def test_new_recordings_never_overwrite_old_ones(tmp_path):
    paths = []
    for _ in range(3):
        sink = RerunSink(tmp_path)
        paths.append(sink.begin_episode("env0_ep0000"))
        sink.log_step(0, np.zeros((H, W, 3), np.uint8), np.ones((H, W)), np.zeros((H, W), np.int32), K, cam_pose(0))
        sink.end_episode()
    assert [p.name for p in paths] == ["env0_ep0000.rrd", "env0_ep0000-1.rrd", "env0_ep0000-2.rrd"]
    again = RerunSink(tmp_path, overwrite=True)
    assert again.begin_episode("env0_ep0000") == paths[0]
    again.close()


def test_cluster_mesh_simplifies_and_keeps_the_shape():
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_sphere(0.5, resolution=60)
    mesh = {"vertices": np.asarray(m.vertices, np.float32), "triangles": np.asarray(m.triangles, np.uint32),
            "colors": np.full((len(m.vertices), 3), 200, np.uint8)}
    out = rs.cluster_mesh(mesh, 0.1)
    assert 0 < len(out["triangles"]) < len(mesh["triangles"]) / 4
    r = np.linalg.norm(out["vertices"], axis=1)
    assert np.abs(r - 0.5).max() < 0.1  # still a sphere
    np.testing.assert_allclose(np.linalg.norm(out["normals"], axis=1), 1.0, atol=1e-5)
    assert (np.einsum("ij,ij->i", out["normals"], out["vertices"]) > 0).mean() > 0.95  # outward, as the input
    assert out["colors"].dtype == np.uint8 and (out["colors"] == 200).all()


def test_options_episodes_and_errors(tmp_path):
    sink = RerunSink(tmp_path / "maps", jpeg_quality=None, log_depth=False, log_instance=False, image_every=0,
                     mesh_every=0, depth_format="float32", blueprint=False)
    rgb = np.zeros((3, H, W), np.uint8)  # channels-first (as the env returns it) is accepted
    for ep in range(2):
        sink.begin_episode(ep)
        for step in range(4):
            sink.log_step(step, torch.from_numpy(rgb), np.ones((1, H, W), np.float32), np.zeros((1, H, W), np.int32),
                          K, cam_pose(step))
            assert not sink.log_meshes(step, {1: (*box(0.1), None)}, {1: pose(1.0)})
    p1 = sink.end_episode()
    assert sorted(p.name for p in (tmp_path / "maps").iterdir()) == ["0000.rrd", "0001.rrd"] and p1.name == "0001.rrd"
    s = summarize_rrd(p1)
    assert "/" + rs.ENTITY_RGB not in s["entities"] and comp(s, rs.object_entity(1), "Mesh3D:vertex_positions") == 0
    assert s["steps"] == (0, 3) and comp(s, rs.ENTITY_CAMERA, "Transform3D:translation") == 4  # only this episode
    assert comp(s, rs.ENTITY_TRAJECTORY, "LineStrips3D:strips") == 2  # step 0 and the final strip at end_episode
    assert sink.end_episode() is None and sink.close() is None

    raw = RerunSink(tmp_path / "one.rrd", jpeg_quality=None, log_depth=True, depth_format="float32")
    raw.log_step(0, rgb, np.ones((H, W), np.float32), np.zeros((H, W), np.int32), K, cam_pose(0))  # auto-begins
    assert raw.close() == tmp_path / "one.rrd"
    s = summarize_rrd(tmp_path / "one.rrd")
    assert comp(s, rs.ENTITY_RGB, "Image:buffer") == 1 and comp(s, rs.ENTITY_DEPTH, "DepthImage:buffer") == 1

    with pytest.raises(ValueError, match="image_every"):
        RerunSink(tmp_path, image_every=-1)
    with pytest.raises(ValueError, match="jpeg_quality"):
        RerunSink(tmp_path, jpeg_quality=0)
    bad = RerunSink(tmp_path / "bad")
    with pytest.raises(ValueError, match="rgb must be"):
        bad.log_step(0, np.zeros((H, W), np.uint8), np.ones((H, W)), np.zeros((H, W), np.int32), K, np.eye(4))
    with pytest.raises(ValueError, match="no pose"):
        bad.log_meshes(0, {7: (*box(0.1), None)}, {})
    bad.close()


# ---------------------------------------------------------------------- real frames
@pytest.fixture(scope="module")
def kitchen_frames():
    from imap.envs import KitchenEnv

    env = KitchenEnv({"scenes": "tiny_kitchen"}, num_envs=None)
    td = env.reset()
    kitchen = env.kitchens[0]
    objs = [inf for inf in kitchen.infos[1:] if inf.kind == "object"][:2]
    gt = {inf.id: (inf.mesh_vertices.astype(np.float32), inf.mesh_triangles.astype(np.int32), None) for inf in objs}
    names = {inf.id: inf.name for inf in kitchen.infos[1:]}
    frames = []
    for _ in range(12):
        frames.append({k: td[k].numpy().copy() for k in ("rgb", "depth", "instance", "K", "T_world_cam", "T_world_obj")}
                      | {"held_object": int(td["held_object"])})
        td["action"] = torch.tensor(1)
        td = env.step(td)["next"]
    env.close()
    return frames, gt, names


def test_real_kitchen_frames(tmp_path, kitchen_frames):
    frames, gt, names = kitchen_frames
    sink = RerunSink(tmp_path, image_every=2, mesh_every=5, skip_unchanged_meshes=False)
    sink.begin_episode("tiny")
    for step, f in enumerate(frames):
        sink.log_step(step, f["rgb"], f["depth"], f["instance"], f["K"], f["T_world_cam"], f["held_object"],
                      observed_voxels={i: 100 + step for i in gt}, object_names=names, T_world_obj=f["T_world_obj"])
        sink.log_meshes(step, gt, f["T_world_obj"], names=names)
    path = sink.end_episode()
    s = summarize_rrd(path)
    n = len(frames)
    assert comp(s, rs.ENTITY_RGB, "EncodedImage:blob") == len(range(0, n, 2))
    assert comp(s, rs.ENTITY_CAMERA, "Transform3D:translation") == n
    for i in gt:
        assert comp(s, rs.object_entity(i, names[i]), "Mesh3D:vertex_positions") == len(range(0, n, 5))
        assert comp(s, rs.object_entity(i, names[i], rs.ENTITY_OBJECT_VOXELS), "Scalars:scalars") == n
    # the JPEG decodes to the camera's resolution
    from PIL import Image

    rb = [c.to_record_batch() for c in RrdReader(path).stream() if c.entity_path == "/" + rs.ENTITY_RGB][0]
    blob = bytes(rb.column("EncodedImage:blob").to_pylist()[0][0])
    assert Image.open(io.BytesIO(blob)).size == (frames[0]["rgb"].shape[2], frames[0]["rgb"].shape[1])

    # imap-replay --check on it
    assert main(["--check", str(path)]) == 0


# ---------------------------------------------------------------------- imap-replay
def test_replay_check_and_latest(tmp_path, capsys):
    _, old = write_synthetic(tmp_path / "runs" / "a" / "maps", episode=0)
    _, new = write_synthetic(tmp_path / "runs" / "b" / "maps", episode=1)
    os.utime(old, (time.time() - 100, time.time() - 100))
    assert find_latest(tmp_path / "runs") == new
    assert main(["--print-only", "--latest", "--runs-dir", str(tmp_path / "runs")]) == 0
    out = capsys.readouterr().out
    assert str(new) in out and "/world/camera/rgb" in out and "EncodedImage:blob=9" in out


def test_replay_errors(tmp_path):
    with pytest.raises(SystemExit, match="no such recording: .*missing.rrd"):
        main(["--check", str(tmp_path / "missing.rrd")])
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit, match=f"no recordings found: .*{tmp_path / 'empty'}"):
        main(["--latest", "--runs-dir", str(tmp_path / "empty")])
    with pytest.raises(SystemExit, match="does not exist"):
        main(["--latest", "--runs-dir", str(tmp_path / "nope")])
    (tmp_path / "junk.rrd").write_bytes(b"not a recording")
    with pytest.raises(SystemExit, match="not a readable Rerun recording"):
        main(["--check", str(tmp_path / "junk.rrd")])
    with pytest.raises(SystemExit, match="give exactly one of a .rrd file, --latest or --policy"):
        main([])


def test_replay_headless_uses_web_viewer(tmp_path, monkeypatch, capsys):
    """Without a display the viewer is `rerun --serve-web` (idle at no CPU) and the file is served over
    HTTP by imap-replay (run_viewer is stubbed: no viewer runs)."""
    import urllib.request

    _, path = write_synthetic(tmp_path)
    calls = []

    def fake_viewer(cmd):  # while "the viewer runs", the recording is served with CORS
        calls.append(cmd)
        if "--serve-web" not in cmd:
            return 0
        url = capsys.readouterr().out.split("url=")[1].split()[0]
        from urllib.parse import unquote

        with urllib.request.urlopen(unquote(url), timeout=10) as r:
            assert r.headers["Access-Control-Allow-Origin"] == "*" and r.read() == path.read_bytes()
        return 0

    monkeypatch.setattr(replay, "run_viewer", fake_viewer)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(replay.sys, "platform", "linux")
    assert main([str(path), "--file-port", "0"]) == 0
    cmd = calls[-1]
    assert cmd[0] == str(replay.rerun_binary()) and os.path.exists(cmd[0])
    assert "--serve-web" in cmd and "--web-viewer" not in cmd and str(path) not in cmd
    assert cmd[cmd.index("--bind") + 1] == "127.0.0.1"
    monkeypatch.setenv("DISPLAY", ":0")
    assert main([str(path)]) == 0 and "--serve-web" not in calls[-1] and calls[-1][-1] == str(path)


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGINT"])
def test_replay_ends_its_viewer_on_sigterm_as_on_ctrl_c(tmp_path, sig):
    """imap-replay killed with SIGTERM (or Ctrl-C) leaves no viewer behind: a stand-in viewer
    (RERUN_CLI_PATH, a script that writes its pid and sleeps) must be gone afterwards."""
    import signal
    import sys

    _, path = write_synthetic(tmp_path)
    pid_file = tmp_path / "viewer.pid"
    fake = tmp_path / "rerun"
    fake.write_text(f"#!/bin/sh\necho $$ > {pid_file}\nexec sleep 600\n")
    fake.chmod(0o755)
    env = {**os.environ, "RERUN_CLI_PATH": str(fake), "PYTHONPATH": os.pathsep.join(sys.path)}
    env.pop("DISPLAY", None)
    env.pop("WAYLAND_DISPLAY", None)
    proc = subprocess.Popen([sys.executable, "-m", "imap.cli.replay", str(path), "--file-port", "0"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        for _ in range(200):
            if pid_file.exists() and pid_file.read_text().strip():
                break
            time.sleep(0.1)
        viewer = int(pid_file.read_text())
        os.kill(viewer, 0)  # running
        proc.send_signal(getattr(signal, sig))
        proc.wait(timeout=20)
        for _ in range(50):
            try:
                os.kill(viewer, 0)
            except ProcessLookupError:
                break
            time.sleep(0.1)
        else:
            pytest.fail("the viewer outlived imap-replay")
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + getattr(signal, sig)


def test_a_recording_cut_at_any_offset_is_read_or_refused_in_one_line(tmp_path, capsys):
    """Issue 27's matrix: a recording cut at every kind of offset — empty, inside the 12-byte header,
    right after it, inside a message's 16-byte frame, inside its payload, on a message boundary, just
    before the footer — is read to its last whole message by ``imap-replay --check`` (exit 0, "CUT
    SHORT" when there is no footer) or refused with one line (exit 1, no traceback); the complete
    file reads as complete."""
    import struct

    sink = RerunSink(tmp_path, image_every=1, mesh_every=5, flush_every=3)
    sink.begin_episode("whole", names={1: "Apple_1"}, kinds={1: "object"})
    for step in range(8):
        sink.log_step(step, np.zeros((H, W, 3), np.uint8), np.ones((H, W), np.float32), np.ones((H, W), np.int32),
                      K, cam_pose(step), observed_voxels={1: step})
    sink.end_episode()
    data = sink.file.read_bytes()
    bounds, off = [], 12  # message boundaries: the header is 12 bytes, each message [kind][length][payload]
    while True:  # up to the footer message (a trailer follows it)
        bounds.append(off)
        kind, length = struct.unpack("<QQ", data[off:off + 16])
        off += 16 + length
        if kind == rs._FOOTER_KIND:
            break
    assert off <= len(data) and len(bounds) >= 3
    first = bounds[1]
    offsets = {"empty": 0, "in the magic": 2, "in the header": 8, "after the header": 12, "in a frame": first + 7,
               "in a payload": first + 16 + 3, "on a boundary": bounds[2], "before the footer": bounds[-1],
               "one byte short": len(data) - 1}
    results = []
    for what, n in offsets.items():
        cut = tmp_path / f"cut_{n}.rrd"
        cut.write_bytes(data[:n])
        capsys.readouterr()
        try:
            rc = main(["--check", str(cut)])
        except SystemExit as exit_:  # a message as the exit code: Python prints it, exit status 1
            rc = exit_.code
        out, err = capsys.readouterr()
        if isinstance(rc, str):
            rc, err = 1, err + rc
        assert "Traceback" not in out + err, (what, out, err)
        refused = rc == 1 and len(err.strip().splitlines()) == 1 and str(cut) in err and "not a readable" in err
        read = rc == 0 and ("CUT SHORT" in out) == (n < off)  # cut in the trailer after the footer: whole
        assert refused or read, (what, rc, out, err)
        if n < bounds[1]:  # no whole header, or no whole message after it: nothing to read
            assert refused, (what, rc, out, err)
        if n >= bounds[-1]:  # the data flushed: it reads
            assert read, (what, rc, out, err)
        results.append((n, read))
    assert [r for _, r in sorted(results)] == sorted(r for _, r in results)  # a longer cut never reads less
    whole = tmp_path / "whole_copy.rrd"
    whole.write_bytes(data)
    assert main(["--check", str(whole)]) == 0 and "CUT SHORT" not in capsys.readouterr().out


def test_bad_replay_arguments_are_refused_before_the_heavy_imports():
    """Issue 24: a bad --steps, --scene or --policy took 11-14 s to be refused (torch, SAPIEN first);
    now each is one line before torch is imported."""
    import sys

    code = ("import sys\nfrom imap.cli.replay import main\n"
            "for argv in (['--policy', 'random', '--steps', '0'], ['--policy', 'interact_nav', '--scene', 'nope'],"
            " ['--policy', 'nope.pt']):\n"
            "    try:\n        main(argv)\n    except SystemExit as e:\n        print(e)\n"
            "print('torch loaded:', 'torch' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    lines = out.stdout.strip().splitlines()
    assert lines[:3] == ["imap-replay: --steps must be >= 1, got 0", lines[1], lines[2]], out
    assert lines[1].startswith("imap-replay: unknown scene 'nope'") and "no such checkpoint 'nope.pt'" in lines[2]
    assert lines[3] == "torch loaded: False", out


def test_a_taken_web_port_is_one_line_before_any_address(tmp_path, capsys):
    """Issue 24: a taken --web-port printed an "Open:" address, then Rerun's own ANSI warning, exit 1."""
    import socket

    sink = RerunSink(tmp_path)
    path = sink.begin_episode("port", names={1: "Apple_1"}, kinds={1: "object"})
    sink.log_step(0, np.zeros((H, W, 3), np.uint8), np.ones((H, W), np.float32), np.ones((H, W), np.int32),
                  K, cam_pose(0), observed_voxels={1: 1})
    sink.end_episode()
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(SystemExit, match=f"--web-port {port} is in use on 127.0.0.1.*choose another"):
            main([str(path), "--web", "--web-port", str(port)])
    assert "Open:" not in capsys.readouterr().out


def test_a_recorded_policy_gets_its_own_colour(tmp_path):
    """Issue 24: every recorded path was amber (record_label was never passed); imap-replay's
    recordings now carry the policy's name to the recorder."""
    from imap.factory import build_env, find_transform
    from imap.rl.record import _label
    from imap.transforms import MapRecording

    run = tmp_path / "nav__0__20261222-010101"
    (run / "checkpoints").mkdir(parents=True)
    assert [_label(x) for x in ("interact_nav", "imap/checkpoints/nav.pt", run, run / "checkpoints" / "latest.pt",
                                tmp_path / "mine.pt")] == ["interact_nav", "nav", "nav", "nav", "mine"]
    env = build_env({"env": {"scenes": "tiny_kitchen"}}, num_envs=1, seed=0, mapping={"enabled": True},
                    record_dir=tmp_path / "rec", record_label="nav")
    try:
        assert find_transform(env, MapRecording).label == "nav"
        assert rs.policy_rgb("nav") != rs.policy_rgb(None)
    finally:
        env.close()


def test_a_recorded_episode_shows_the_room_from_its_first_step_and_the_policy_inputs(tmp_path):
    """Issue 24: the room and furniture appeared only at step 200; the affordance channels (the policy's
    input), OC / PC / completeness / reward, a description and a name saying who and where were missing."""
    from imap.rl.record import record_episode

    path = record_episode(None, "tiny_kitchen", tmp_path, steps=12)
    s = summarize_rrd(path)
    ents = s["entities"]
    scene = {e: v for e, v in ents.items() if e.startswith(f"/{rs.ENTITY_SCENE}/")}
    assert f"/{rs.ENTITY_SCENE}/room" in scene and len(scene) >= 3, sorted(ents)
    assert all(v["static"] and v["components"].get("LineStrips3D:strips") == 1 for v in scene.values())
    # one affordance picture with every rgb one (the reset's frame and 12 steps)
    assert comp(s, rs.ENTITY_AFFORDANCE, "SegmentationImage:buffer") == comp(s, rs.ENTITY_RGB, "EncodedImage:blob") == 13
    for name in ("OC", "PC", "completeness"):
        assert comp(s, f"{rs.ENTITY_EPISODE}/{name}", "Scalars:scalars") == 12, (name, sorted(ents))
    for name in ("reward", "episode"):
        assert comp(s, f"{rs.ENTITY_REWARD}/{name}", "Scalars:scalars") == 12, name
    assert ents[f"/{rs.ENTITY_DESCRIPTION}"]["static"]
    rb = [c.to_record_batch() for c in RrdReader(path).stream() if c.entity_path == f"/{rs.ENTITY_DESCRIPTION}"][0]
    text = rb.column("TextDocument:text").to_pylist()[0][0]
    assert text.startswith("### random on tiny_kitchen, episode 0") and "affordance" in text
    names = [c.to_record_batch() for c in RrdReader(path).stream() if "RecordingInfo:name" in
             c.to_record_batch().schema.names]
    assert names and names[0].column("RecordingInfo:name").to_pylist()[0][0] == "random on tiny_kitchen, episode 0 (env 0)"


def test_affordance_overlay_colours_each_channel_and_checks_its_size():
    from imap.viz import AFFORDANCE_RGB, affordance_overlay

    rgb = np.full((4, 5, 3), 200, np.uint8)
    aff = np.zeros((2, 4, 5), np.uint8)
    aff[0, 0, 0] = aff[1, 3, 4] = 1
    out = affordance_overlay(rgb, aff, ["take", "put"], dim=0.5, opacity=1.0)
    assert out[0, 0].tolist() == list(AFFORDANCE_RGB["take"]) and out[3, 4].tolist() == list(AFFORDANCE_RGB["put"])
    assert out[1, 1].tolist() == [100, 100, 100]
    with pytest.raises(ValueError, match=r"affordance must be \(A, 4, 5\)"):
        affordance_overlay(rgb, aff[:, :3], ["take", "put"])


def test_feature_edges_of_a_box_are_its_twelve_edges():
    V, F = box(0.5)
    e = rs.feature_edges(V, F)
    assert len(e) == 12
    d = np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1)
    np.testing.assert_allclose(d, 1.0)  # no diagonals
    assert len(rs.feature_edges(V, F[:1])) == 3  # one triangle: its open edges


def test_a_new_recording_is_opened_by_a_light_process_without_rerun_banners(tmp_path):
    """Issue 24: after recording, imap-replay kept ~1 GB resident (torch, SAPIEN, the mapper) just to
    serve the file, and Rerun's own addresses followed imap's. The viewer part now replaces the
    recording process (exec, same pid) and Rerun's INFO lines are off."""
    import signal
    import sys

    import psutil

    pid_file = tmp_path / "viewer.pid"
    fake = tmp_path / "rerun"  # a stand-in viewer that says what RUST_LOG it got
    fake.write_text(f"#!/bin/sh\necho $$ > {pid_file}\necho \"RUST_LOG=$RUST_LOG\"\nexec sleep 600\n")
    fake.chmod(0o755)
    env = {**os.environ, "RERUN_CLI_PATH": str(fake), "PYTHONPATH": os.pathsep.join(sys.path)}
    for k in ("DISPLAY", "WAYLAND_DISPLAY", "RUST_LOG"):
        env.pop(k, None)
    proc = subprocess.Popen([sys.executable, "-m", "imap.cli.replay", "--policy", "random", "--scene", "tiny_kitchen",
                             "--steps", "4", "--out", str(tmp_path / "rec"), "--no-progress", "--file-port", "0",
                             "--web-port", "0", "--grpc-port", "0"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        for _ in range(1200):
            if pid_file.exists() and pid_file.read_text().strip():
                break
            assert proc.poll() is None, proc.stdout.read()
            time.sleep(0.1)
        time.sleep(0.5)
        rss_mb = psutil.Process(proc.pid).memory_info().rss / 2**20
        assert rss_mb < 250, f"imap-replay serves the recording with {rss_mb:.0f} MB resident"
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, out
    assert "imap-replay: recorded" in out and out.count("Open:") == 1 and "RUST_LOG=warn" in out, out
