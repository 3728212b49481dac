"""``imap-replay``: open a recorded mapping episode (``.rrd``, written by
:class:`imap.mapping.rerun_sink.RerunSink`) in the Rerun viewer, or check it.

Usage::

    imap-replay runs/<run>/maps/0003.rrd         # native viewer; web viewer on a headless machine
    imap-replay --latest [--runs-dir runs]        # the newest .rrd under runs/
    imap-replay --check FILE                      # load it, print entity paths and row counts, no viewer
    imap-replay --web FILE                        # force the web viewer (http://127.0.0.1:9090)
    imap-replay --checkpoint interact_nav --scene kitchen_eval_00 --steps 200 --bag OUT
        [--bag-format ros1,ros2,flat] [--rate HZ] [--ros2-storage mcap|sqlite3] [--bag-points]
        [--bag-compress] [--overwrite]
                                                  # record a new episode and export it for ROS (docs/ros.md)

With ``--bag OUT`` the new episode is also written to the directory ``OUT`` as a ROS 1 bag, a ROS 2
bag and panoptic_mapping's flat dataset (:mod:`imap.io.ros`), next to its ``.rrd``; the paths and
sizes are printed and no viewer is opened. A bad ``OUT``, or an existing one without
``--overwrite``, is refused before the episode runs; an interrupted run leaves no ``OUT``.

The viewer is the ``rerun`` binary shipped in the rerun-sdk wheel (``rerun_cli/rerun``, overridable
with ``RERUN_CLI_PATH``), run as a subprocess. Without ``DISPLAY``/``WAYLAND_DISPLAY`` (Linux) it runs
``rerun --web-viewer --bind 127.0.0.1 FILE``: a web viewer on ``--web-port`` (default 9090) that streams
the file over gRPC on ``--grpc-port`` (default 9876). Both are bound to localhost; from another
machine forward both ports, e.g. ``ssh -L 9090:localhost:9090 -L 9876:localhost:9876 HOST``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path
from urllib.parse import quote

#: Rerun-internal columns that are not logged components
_CONTROL_PREFIX = "rerun."


def rerun_binary() -> Path:
    """The ``rerun`` CLI binary: ``$RERUN_CLI_PATH``, the one in the rerun-sdk wheel, or ``rerun`` on PATH."""
    if os.environ.get("RERUN_CLI_PATH"):
        return Path(os.environ["RERUN_CLI_PATH"])
    tried = []
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).parent / ("rerun.exe" if sys.platform.startswith("win") else "rerun")
        if sys.platform == "darwin":
            app = Path(rerun_cli.__file__).parent / "Rerun.app" / "Contents" / "MacOS" / "Rerun"
            if app.exists():
                return app
        if exe.exists():
            return exe
        tried.append(str(exe))
    except ImportError:
        tried.append("the rerun_cli package (not installed)")
    which = shutil.which("rerun")
    if which:
        return Path(which)
    raise SystemExit(f"imap-replay: cannot find the rerun viewer binary (looked at {', '.join(tried)} and "
                     f"'rerun' on PATH); is rerun-sdk installed in this environment?")


def has_display() -> bool:
    """Whether a native viewer window can open (Linux: ``DISPLAY`` or ``WAYLAND_DISPLAY``; other OSes: yes)."""
    if sys.platform.startswith("linux") or sys.platform.startswith("freebsd"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def summarize_rrd(path: str | Path) -> dict:
    """Load a recording and count what it holds.

    Returns:
        ``{"path", "recordings": [(application_id, recording_id)], "entities": {entity_path:
        {"rows": rows (static rows included), "static": bool, "components": {component: non-null rows}}},
        "timelines": sorted names, "steps": (first, last) of the ``step`` timeline or None}``.

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file is not a readable Rerun recording.
    """
    from rerun.chunk import RrdReader

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such recording: {path.resolve()}")
    try:
        reader = RrdReader(path)
        stores = reader.recordings()
        if not stores:
            raise ValueError("it holds no recording store")
        entities: dict[str, dict] = {}
        timelines: set[str] = set()
        steps: list[int] = []
        for store in stores:
            for chunk in reader.stream(store=store):
                rb = chunk.to_record_batch()
                tl = set(chunk.timeline_names)
                timelines |= tl
                e = entities.setdefault(chunk.entity_path, {"rows": 0, "static": False, "components": {}})
                e["rows"] += chunk.num_rows
                e["static"] = e["static"] or chunk.is_static
                for name in rb.schema.names:
                    if name.startswith(_CONTROL_PREFIX) or name in tl:
                        continue
                    col = rb.column(name)
                    e["components"][name] = e["components"].get(name, 0) + len(col) - col.null_count
                if "step" in tl and chunk.num_rows:
                    col = rb.column("step")
                    vals = [v for v in col.to_pylist() if v is not None]
                    if vals:
                        steps += [min(vals), max(vals)]
    except (FileNotFoundError, ValueError):
        raise
    except Exception as err:  # rerun raises its own error types for corrupt / foreign files
        raise ValueError(f"{path} is not a readable Rerun recording: {err}") from err
    return {
        "path": path,
        "recordings": [(s.application_id, s.recording_id) for s in stores],
        "entities": dict(sorted(entities.items())),
        "timelines": sorted(timelines),
        "steps": (min(steps), max(steps)) if steps else None,
    }


def format_summary(summary: dict) -> str:
    """Human-readable listing of :func:`summarize_rrd`'s result (one line per entity)."""
    size = summary["path"].stat().st_size
    lines = [f"{summary['path']}  ({size / 1024:.1f} KiB)"]
    for app, rec in summary["recordings"]:
        lines.append(f"  recording {app} / {rec}")
    st = summary["steps"]
    lines.append(f"  timelines: {', '.join(summary['timelines']) or '-'}"
                 + (f"; steps {st[0]}..{st[1]}" if st else ""))
    lines.append(f"  {len(summary['entities'])} entities:")
    w = max((len(p) for p in summary["entities"]), default=0)
    for p, e in summary["entities"].items():
        comps = ", ".join(f"{c}={n}" for c, n in sorted(e["components"].items()))
        lines.append(f"    {p:<{w}}  rows={e['rows']:<5d}{' static' if e['static'] else ''}  {comps}")
    return "\n".join(lines)


def find_latest(runs_dir: str | Path) -> Path:
    """The most recently modified ``.rrd`` under ``runs_dir`` (recursively)."""
    root = Path(runs_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"no recordings found: runs directory {root.resolve()} does not exist "
                                f"(pass --runs-dir DIR or a file path)")
    files = [p for p in root.rglob("*.rrd") if p.is_file()]
    if not files:
        raise FileNotFoundError(f"no recordings found: no *.rrd file under {root.resolve()} "
                                f"(searched {root.resolve()}/**/*.rrd; recordings are written to runs/<run>/maps/)")
    return max(files, key=lambda p: p.stat().st_mtime)


def viewer_command(path: str | Path, web: bool, web_port: int = 9090, grpc_port: int = 9876,
                   bind: str = "127.0.0.1") -> list[str]:
    """The ``rerun`` command line that shows ``path`` (native window, or a web viewer bound to ``bind``)."""
    cmd = [str(rerun_binary())]
    if web:
        cmd += ["--web-viewer", "--bind", bind, "--web-viewer-port", str(web_port), "--port", str(grpc_port)]
    return cmd + [str(path)]


def web_url(web_port: int = 9090, grpc_port: int = 9876, host: str = "127.0.0.1") -> str:
    """The browser address of the web viewer started by :func:`viewer_command` (``web=True``)."""
    return f"http://{host}:{web_port}/?url=" + quote(f"rerun+http://{host}:{grpc_port}/proxy", safe="")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="imap-replay",
        description="Open a recorded imap mapping episode (.rrd) in the Rerun viewer (web viewer when "
                    "there is no display), or check it.")
    p.add_argument("file", nargs="?", help="the .rrd recording to open")
    p.add_argument("--latest", action="store_true", help="open the newest .rrd under --runs-dir")
    p.add_argument("--runs-dir", default="runs", help="where --latest looks (recursively; default: runs)")
    p.add_argument("--checkpoint", help="record a new episode with this training checkpoint's policy "
                   "(or 'random'), then open it")
    p.add_argument("--scene", default="kitchen_eval_00", help="scene of the recorded episode (default kitchen_eval_00)")
    p.add_argument("--seed", type=int, default=0, help="episode seed of the recorded episode")
    p.add_argument("--steps", type=int, default=None, help="episode length (default: the checkpoint's max_steps)")
    p.add_argument("--out", default=None, help="where the new recording goes (default runs/replays/<scene>)")
    b = p.add_argument_group("ROS export (with --checkpoint; see docs/ros.md)")
    b.add_argument("--bag", metavar="OUT", default=None,
                   help="also export the recorded episode to the directory OUT: ROS 1 bag, ROS 2 bag, "
                        "panoptic_mapping flat dataset, labels.csv (no viewer is opened)")
    b.add_argument("--bag-format", default="ros1,ros2,flat",
                   help="comma-separated formats out of ros1, ros2, flat (default: all three)")
    b.add_argument("--rate", type=float, default=10.0, help="frames per second of the timestamps (default 10)")
    b.add_argument("--ros2-storage", default="mcap", help="ROS 2 bag storage: mcap (default) or sqlite3")
    b.add_argument("--bag-points", action="store_true",
                   help="also write <camera>/depth/points (sensor_msgs/PointCloud2, for voxblox)")
    b.add_argument("--bag-compress", action="store_true",
                   help="compress the bags (ROS 1: LZ4 chunks; ROS 2: zstd MCAP chunks / zstd messages with sqlite3)")
    b.add_argument("--overwrite", action="store_true", help="replace an earlier export at OUT")
    p.add_argument("--check", "--print-only", dest="check", action="store_true",
                   help="only load the file and print its entity paths and row counts (no viewer)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--web", dest="web", action="store_true", default=None,
                   help="serve the web viewer even if a display is available")
    g.add_argument("--native", dest="web", action="store_false", help="open the native viewer even without a display")
    p.add_argument("--web-port", type=int, default=9090, help="HTTP port of the web viewer (default 9090)")
    p.add_argument("--grpc-port", type=int, default=9876, help="gRPC port the web viewer streams from (default 9876)")
    p.add_argument("--bind", default="127.0.0.1",
                   help="address the web viewer binds to (default 127.0.0.1; 0.0.0.0 exposes it to the network)")
    return p


def _shipped(checkpoint: str) -> str:
    """A shipped policy's name (``interact_nav``) -> its file; anything else is returned as given."""
    from imap.eval.policies import shipped_checkpoints

    return str(shipped_checkpoints().get(checkpoint, checkpoint))


def _bag_recorder(args: argparse.Namespace):
    """The :class:`~imap.transforms.rosbag.RosbagRecorder` of ``--bag`` and its options (ValueError if bad)."""
    from imap.io.ros import RosExportConfig
    from imap.transforms.rosbag import RosbagRecorder

    formats = tuple(f.strip() for f in args.bag_format.split(",") if f.strip())
    try:
        cfg = RosExportConfig(formats=formats, rate_hz=args.rate, ros2_storage=args.ros2_storage,
                              pointcloud=args.bag_points, compress=args.bag_compress)
    except ValueError as err:  # name the command-line options, not the config fields
        msg = str(err)
        for field, flag in (("formats", "--bag-format"), ("rate_hz", "--rate"), ("ros2_storage", "--ros2-storage")):
            msg = msg.replace(field, flag)
        raise ValueError(msg) from None
    return RosbagRecorder(args.bag, cfg, overwrite=args.overwrite, single_episode=True)


@contextlib.contextmanager
def _sigterm_as_exit():
    """Turn SIGTERM into ``SystemExit`` while recording, so that ``finally`` blocks remove partial output."""
    def handler(signum, frame):
        raise SystemExit(128 + signum)

    if threading.current_thread() is not threading.main_thread():  # signals can only be set there
        yield
        return
    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if sum(map(bool, (args.latest, args.file, args.checkpoint))) != 1:
        raise SystemExit("imap-replay: give exactly one of a .rrd file, --latest or --checkpoint (see imap-replay --help)")
    if args.bag is not None and not args.checkpoint:
        raise SystemExit("imap-replay: --bag exports a newly recorded episode: give --checkpoint CKPT (or random) too")
    if args.checkpoint:
        from imap.rl.record import record_episode
        from imap.sim.scenes import resolve_scenes

        recorder = None
        try:
            resolve_scenes(args.scene)
            if args.bag is not None:
                recorder = _bag_recorder(args)  # checks OUT and the options before the episode runs
            out = Path(args.out or Path(args.runs_dir) / "replays" / args.scene)
            ckpt = None if args.checkpoint == "random" else _shipped(args.checkpoint)
            with _sigterm_as_exit():
                args.file = str(record_episode(ckpt, args.scene, out, seed=args.seed, steps=args.steps,
                                               transforms=[recorder] if recorder is not None else ()))
                bags = recorder.dump() if recorder is not None else []
        except (FileNotFoundError, ValueError) as err:
            raise SystemExit(f"imap-replay: {err}") from None
        finally:
            if recorder is not None:
                recorder.close()  # drops an unfinished export (interrupt, error)
        print(f"imap-replay: recorded {args.file}", flush=True)
        if recorder is not None:
            from imap.io.ros import dir_size_mb

            for bag in bags:
                print(f"imap-replay: exported {bag}", flush=True)
                for name in sorted(p.name for p in bag.iterdir()):
                    print(f"  {name:<24s} {dir_size_mb(bag / name):8.2f} MB")
            print(f"  open the map with: imap-replay {args.file}")
            return 0
    try:
        path = find_latest(args.runs_dir) if args.latest else Path(args.file)
        if not path.is_file():
            raise FileNotFoundError(f"no such recording: {path.resolve()}")
        summary = summarize_rrd(path)
    except (FileNotFoundError, ValueError) as err:
        raise SystemExit(f"imap-replay: {err}") from None
    if args.check:
        print(format_summary(summary))
        return 0

    web = (not has_display()) if args.web is None else args.web
    cmd = viewer_command(path, web=web, web_port=args.web_port, grpc_port=args.grpc_port, bind=args.bind)
    if web:
        host = "127.0.0.1" if args.bind in ("0.0.0.0", "::") else args.bind
        why = "" if args.web else " (no DISPLAY/WAYLAND_DISPLAY: no window can open)"
        print(f"imap-replay: serving {path} in the Rerun web viewer{why}.\n"
              f"  Open:  {web_url(args.web_port, args.grpc_port, host)}\n"
              f"  Remote machine? forward both ports: ssh -L {args.web_port}:localhost:{args.web_port} "
              f"-L {args.grpc_port}:localhost:{args.grpc_port} <host>\n"
              f"  Ctrl-C stops the server.", flush=True)
    else:
        print(f"imap-replay: opening {path} in the Rerun viewer", flush=True)
    try:
        return subprocess.call(cmd)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
