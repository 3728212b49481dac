"""Exporting an episode for ROS (ROS 1 bag + ROS 2 bag + flat dataset) vs. recording it to ``.rrd``.

``python -m imap.bench.ros [--scene kitchen_eval_00] [--steps 200] [--repeats 3] [--out DIR]`` runs
one episode (uniformly random actions, seeded) on the scene and keeps its frames (the reset frame
and one per step). On those same frames, in one process, interleaved, best of ``--repeats``:

* ``rrd_s``: :class:`~imap.io.rerun.RerunSink` with the settings
  :class:`~imap.transforms.PanopticMapping` records with (JPEG colour, uint16-mm depth, instance
  ids, camera pose and intrinsics, trajectory): ``begin_episode``, one ``log_step`` per frame,
  ``end_episode`` (file flushed and closed). Map meshes are not included: they come from the mapper,
  not from the frames, and are not exported to ROS either.
* ``export_s``: :class:`~imap.io.ros.EpisodeExporter` writing all three formats (default topics, no
  point cloud, uncompressed bags), closed and renamed into place; ``by_format_s`` each format
  alone; ``export_compressed_s`` all three with ``compress=True`` (LZ4 / zstd bags).

Last line: ``{"bench": "ros", "export_s": ..., "rrd_s": ..., "ratio": export_s / rrd_s,
"sizes_mb": {"ros1", "ros2", "flat", "export", "rrd"}, ...}`` (the target is ratio <= 2).
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from imap import keys
from imap.io.ros import FLAT_DIR, FORMATS, ROS1_BAG, ROS2_BAG, EpisodeExporter, dir_size_mb


def episode_frames(scene: str, steps: int, seed: int = 0):
    """Run one random-action episode of ``steps`` steps; returns its frames and the label table."""
    from imap.envs import KitchenEnv
    from imap.transforms.rosbag import kitchen_labels

    env = KitchenEnv({"scenes": scene, "max_steps": steps}, num_envs=1, seed=seed)
    try:
        torch.manual_seed(seed)
        td = env.rollout(steps, break_when_any_done=True)[0]
        labels = kitchen_labels(env.kitchens[0])
    finally:
        env.close()
    frames = []
    for f in [td[0]] + [td[i]["next"] for i in range(td.shape[0])]:
        frames.append({"rgb": f[keys.RGB].numpy(), "depth": f[keys.DEPTH].numpy()[0],
                       "instance": f[keys.INSTANCE].numpy()[0], "K": f[keys.K].numpy(),
                       "T": f[keys.T_WORLD_CAM].numpy(), "held": int(f[keys.HELD_OBJECT]),
                       "T_obj": f[keys.T_WORLD_OBJ].numpy()})
    return frames, labels


def time_rrd(frames, path: Path) -> float:
    from imap.io.rerun import RerunSink

    t0 = time.perf_counter()
    sink = RerunSink(path.parent)
    sink.begin_episode("bench", path=path)
    for i, f in enumerate(frames):
        sink.log_step(i, f["rgb"], f["depth"], f["instance"], f["K"], f["T"], held_object=f["held"],
                      T_world_obj=f["T_obj"])
    sink.end_episode()
    return time.perf_counter() - t0


def time_export(frames, labels, path: Path, formats=FORMATS, compress: bool = False) -> float:
    t0 = time.perf_counter()
    with EpisodeExporter(path, labels, {"formats": formats, "compress": compress}, overwrite=True) as ex:
        for i, f in enumerate(frames):
            ex.write(i, np.ascontiguousarray(f["rgb"].transpose(1, 2, 0)), f["depth"], f["instance"], f["K"], f["T"])
    return time.perf_counter() - t0


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scene", default="kitchen_eval_00")
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", default=None, help="keep the outputs here (default: a temporary directory, removed)")
    args = p.parse_args(argv)
    if args.steps < 1 or args.repeats < 1:
        raise SystemExit("imap.bench.ros: --steps and --repeats must be >= 1")
    t0 = time.perf_counter()
    frames, labels = episode_frames(args.scene, args.steps)
    episode_s = time.perf_counter() - t0
    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="imap_bench_ros_"))
    root.mkdir(parents=True, exist_ok=True)
    try:
        time_rrd(frames[:5], root / "warmup.rrd"), time_export(frames[:5], labels, root / "warmup")  # imports, codegen
        rrd, export, packed, by_format = [], [], [], {f: [] for f in FORMATS}
        for _ in range(args.repeats):
            rrd.append(time_rrd(frames, root / "episode.rrd"))
            export.append(time_export(frames, labels, root / "episode"))
            packed.append(time_export(frames, labels, root / "compressed", compress=True))
            for fmt in FORMATS:
                by_format[fmt].append(time_export(frames, labels, root / f"only_{fmt}", (fmt,)))
        ep = root / "episode"
        sizes = {"ros1": dir_size_mb(ep / ROS1_BAG), "ros2": dir_size_mb(ep / ROS2_BAG),
                 "flat": dir_size_mb(ep / FLAT_DIR), "export": dir_size_mb(ep), "rrd": dir_size_mb(root / "episode.rrd"),
                 "ros1_compressed": dir_size_mb(root / "compressed" / ROS1_BAG),
                 "ros2_compressed": dir_size_mb(root / "compressed" / ROS2_BAG)}
    finally:
        if not args.out:
            shutil.rmtree(root, ignore_errors=True)
    H, W = frames[0]["depth"].shape
    out = {"bench": "ros", "scene": args.scene, "frames": len(frames), "image": [H, W],
           "export_s": round(min(export), 3), "rrd_s": round(min(rrd), 3), "ratio": round(min(export) / min(rrd), 2),
           "by_format_s": {f: round(min(v), 3) for f, v in by_format.items()},
           "export_compressed_s": round(min(packed), 3),
           "sizes_mb": {k: round(v, 2) for k, v in sizes.items()}, "episode_s": round(episode_s, 1)}
    print(f"scene {args.scene}, {len(frames)} frames ({args.steps} steps + reset) at {W}x{H}, "
          f"best of {args.repeats} (episode itself: {episode_s:.1f} s)")
    print(f"  .rrd (RerunSink)              {out['rrd_s']:7.3f} s   {out['sizes_mb']['rrd']:7.2f} MB")
    print(f"  ROS export, all three formats {out['export_s']:7.3f} s   {out['sizes_mb']['export']:7.2f} MB"
          f"   ratio {out['ratio']:.2f}")
    for f in FORMATS:
        print(f"    {f:<5s} alone                 {out['by_format_s'][f]:7.3f} s   {out['sizes_mb'][f]:7.2f} MB")
    print(f"  the same, bags compressed     {out['export_compressed_s']:7.3f} s   ros1 "
          f"{out['sizes_mb']['ros1_compressed']:.2f} MB, ros2 {out['sizes_mb']['ros2_compressed']:.2f} MB")
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
