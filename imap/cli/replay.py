"""``imap-replay``: open a recorded mapping episode (``.rrd``, written by
:class:`imap.io.rerun.RerunSink`) in the Rerun viewer, or check it.

Usage::

    imap-replay runs/<run>/maps/0003.rrd         # native viewer; web viewer on a headless machine
    imap-replay --latest [--runs-dir runs]        # the newest .rrd under runs/
    imap-replay --check FILE                      # read it, print entity paths and row counts, no viewer
    imap-replay --web FILE                        # force the web viewer (http://127.0.0.1:9090)
    imap-replay --policy interact_nav --scene kitchen_eval_00   # record a new episode, then open it

``--policy`` (alias ``--checkpoint``) takes ``random`` or a checkpoint as ``imap-eval`` names it: a
shipped name (``interact_nav``, ...), a checkpoint file or a run directory (``imap-eval voxels``
records the scripted ``frontier`` and ``autoscan``).
A new recording never replaces an earlier one (``env0_ep0000-1.rrd``, ...).

    imap-replay --checkpoint interact_nav --scene kitchen_eval_00 --steps 200 --bag OUT
        [--bag-format ros1,ros2,flat] [--rate HZ] [--ros2-storage mcap|sqlite3] [--bag-points]
        [--bag-compress] [--overwrite]
                                                  # record a new episode and export it for ROS (docs/ros.md)

With ``--bag OUT`` the new episode is also written to the directory ``OUT`` as a ROS 1 bag, a ROS 2
bag and panoptic_mapping's flat dataset (:mod:`imap.io.ros`), next to its ``.rrd``; the paths and
sizes are printed and no viewer is opened. A bad ``OUT``, or an existing one without
``--overwrite``, is refused before the episode runs; an interrupted run leaves no ``OUT``.

The viewer is the ``rerun`` binary shipped in the rerun-sdk wheel (``rerun_cli/rerun``, overridable
with ``RERUN_CLI_PATH``), run as a child process that ends with ``imap-replay`` (Ctrl-C or SIGTERM).
Without ``DISPLAY``/``WAYLAND_DISPLAY`` (Linux) it runs ``rerun --serve-web --bind 127.0.0.1 FILE``:
the web viewer on ``--web-port`` (default 9090) and a gRPC server on ``--grpc-port`` (default 9876)
that serves the file, both bound to localhost; from another machine forward both ports, e.g.
``ssh -L 9090:localhost:9090 -L 9876:localhost:9876 HOST``. (``--serve-web`` idles at no CPU;
``--web-viewer`` polls a core in Rerun 0.41.)

A recording cut short (a killed run) still opens: ``--check`` reports how far it reads, and the
viewer is given its readable part (a repaired copy in a temporary directory).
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

from imap.io.rerun import format_summary, repaired_copy, summarize_rrd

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


def viewer_command(path: str | Path | None, web: bool, web_port: int = 9090, grpc_port: int = 9876,
                   bind: str = "127.0.0.1") -> list[str]:
    """The ``rerun`` command line: a native window showing ``path``, or (``web``) the web viewer
    bound to ``bind``, serving no file itself: ``rerun --serve-web FILE`` keeps ~0.6 of a core busy
    while idle in Rerun 0.41 (so does ``--web-viewer``), ``rerun --serve-web`` alone idles at 0;
    the file is served by :class:`RecordingServer` and opened by URL (:func:`web_url`)."""
    cmd = [str(rerun_binary())]
    if web:
        return cmd + ["--serve-web", "--bind", bind, "--web-viewer-port", str(web_port), "--port", str(grpc_port)]
    return cmd + [str(path)]


def check_port_free(port: int, bind: str, option: str) -> None:
    """Refuse (one line, before anything is printed or started) a ``port`` that another process holds
    on ``bind``; the Rerun viewer would print its own ANSI warning and exit 1 after our address."""
    import socket

    family = socket.AF_INET6 if ":" in bind else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        try:
            sock.bind((bind, int(port)))
        except OSError as err:
            raise SystemExit(f"imap-replay: {option} {port} is in use on {bind} ({err.strerror}); "
                             f"choose another with {option} N") from None


def web_url(web_port: int = 9090, recording_url: str | None = None, host: str = "127.0.0.1",
            grpc_port: int = 9876) -> str:
    """The browser address of the web viewer of :func:`viewer_command` (``web=True``), opening
    ``recording_url`` (an ``http://`` address of an ``.rrd``; default: the viewer's own gRPC proxy)."""
    src = recording_url if recording_url is not None else f"rerun+http://{host}:{grpc_port}/proxy"
    return f"http://{host}:{web_port}/?url=" + quote(src, safe="")


class RecordingServer:
    """Serves one ``.rrd`` file over HTTP (with CORS, for the web viewer on another port) from a
    daemon thread; idles at no CPU.

    Examples:
        >>> with RecordingServer("runs/x/env0_ep0000.rrd", port=0) as url:   # doctest: +SKIP
        ...     print(url)
        http://127.0.0.1:40123/env0_ep0000.rrd
    """

    def __init__(self, path: str | Path, bind: str = "127.0.0.1", port: int = 9877, host: str | None = None):
        import functools
        import http.server
        import threading

        self.path = Path(path).resolve()
        name = self.path.name

        class Handler(http.server.SimpleHTTPRequestHandler):
            def end_headers(self):
                self.send_header("Access-Control-Allow-Origin", "*")
                super().end_headers()

            def do_GET(self):  # only the recording
                if self.path.split("?")[0].lstrip("/") != name:
                    self.send_error(404, "only the recording is served here")
                    return
                super().do_GET()

            def log_message(self, *args):
                pass

        try:
            self.httpd = http.server.ThreadingHTTPServer(
                (bind, int(port)), functools.partial(Handler, directory=str(self.path.parent)))
        except OSError as err:
            raise SystemExit(f"imap-replay: cannot serve the recording on {bind}:{port} ({err}); "
                             f"pick another --file-port") from None
        self.port = self.httpd.server_address[1]
        self.url = f"http://{host or bind}:{self.port}/{quote(name)}"
        self._thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()

    def __enter__(self) -> str:
        return self.url

    def __exit__(self, *exc) -> None:
        self.close()


def run_viewer(cmd: list[str]) -> int:
    """Run the viewer as a child in its own process group and end it with this process: on Ctrl-C,
    on SIGTERM (``kill``, a job scheduler) and on SIGHUP alike, so no server is left holding its
    ports. Returns its exit code (130 after Ctrl-C, 143 after SIGTERM)."""
    import signal

    # Rerun's INFO lines (its own "Hosting a web-viewer at ..." and gRPC proxy addresses) would follow
    # imap's one address and confuse; its warnings and errors still show (RUST_LOG=warn unless set)
    env = {**os.environ, "RUST_LOG": os.environ.get("RUST_LOG", "warn")}
    proc = subprocess.Popen(cmd, start_new_session=True, env=env)
    got: list[int] = []

    def stop(signum, _frame):
        got.append(signum)
        raise KeyboardInterrupt

    previous = {s: signal.signal(s, stop) for s in (signal.SIGTERM, signal.SIGHUP)}
    try:
        return proc.wait()
    except KeyboardInterrupt:
        return 128 + (got[0] if got else signal.SIGINT)
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        if proc.poll() is None:
            try:
                os.killpg(proc.pid, signal.SIGTERM)
                proc.wait(timeout=5)
            except ProcessLookupError:
                pass
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="imap-replay",
        description="Open a recorded imap mapping episode (.rrd) in the Rerun viewer (web viewer when "
                    "there is no display), or check it.")
    p.add_argument("file", nargs="?", help="the .rrd recording to open")
    p.add_argument("--latest", action="store_true", help="open the newest .rrd under --runs-dir")
    p.add_argument("--runs-dir", default="runs", help="where --latest looks (recursively; default: runs)")
    p.add_argument("--policy", "--checkpoint", dest="checkpoint",
                   help="record a new episode with this policy, then open it: random, a shipped checkpoint "
                        "name such as interact_nav, a checkpoint file or a run directory")
    p.add_argument("--scene", default="kitchen_eval_00", help="scene of the recorded episode (default kitchen_eval_00)")
    p.add_argument("--seed", type=int, default=0, help="episode seed of the recorded episode")
    p.add_argument("--steps", type=int, default=None, help="episode length (default: the checkpoint's max_steps, else 400)")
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
    p.add_argument("--grpc-port", type=int, default=9876, help="gRPC port of the web viewer's server (default 9876)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar while a new episode is recorded")
    p.add_argument("--file-port", type=int, default=9877, help="HTTP port the recording is served on (default 9877)")
    p.add_argument("--bind", default="127.0.0.1",
                   help="address the web viewer binds to (default 127.0.0.1; 0.0.0.0 exposes it to the network)")
    return p


def _viewer_args(args: argparse.Namespace) -> list[str]:
    """The viewer options of ``args`` as command-line arguments (for the fresh process that opens a new
    recording)."""
    out = [] if args.web is None else ["--web" if args.web else "--native"]
    return out + ["--web-port", str(args.web_port), "--grpc-port", str(args.grpc_port),
                  "--file-port", str(args.file_port), "--bind", str(args.bind)]


def _shipped(checkpoint: str) -> str:
    """A shipped policy's name (``interact_nav``) -> its file; anything else is returned as given."""
    from imap.rl.checkpoint_files import shipped_checkpoints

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
def _check_out_dir(out: Path) -> None:
    """``--out`` can hold the new recording: a directory (made if missing) that is writable, not a
    file; a one-line error otherwise (issue 27: it used to fail after the whole episode)."""
    import tempfile

    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a directory: give a directory for the recording")
    parent = next((p for p in [out, *out.parents] if p.exists()), Path("."))
    if not parent.is_dir():
        raise ValueError(f"--out {out}: {parent} is a file, not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as err:
        raise ValueError(f"cannot write to --out {out}: {err.strerror or err}; give a writable directory") from None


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


def _record_new(args: argparse.Namespace) -> int | None:
    """``--policy``: record a new episode (every argument checked before the heavy imports); with
    ``--bag`` export it and return 0; else open it in a fresh process (exec) unless ``--check``."""
    from imap.rl.checkpoint_files import checkpoint_file
    from imap.sim.scenes import resolve_scenes

    recorder = None
    try:  # every check before the heavy imports (torch, SAPIEN): a bad argument is refused at once
        resolve_scenes(args.scene)
        if args.checkpoint not in ("random", "frontier", "autoscan"):
            checkpoint_file(args.checkpoint)
        if args.steps is not None and args.steps < 1:
            raise ValueError(f"--steps must be >= 1, got {args.steps}")
        if args.checkpoint in ("frontier", "autoscan"):
            raise ValueError(f"--policy {args.checkpoint}: recording takes random or a checkpoint (a shipped "
                             f"name, a file or a run directory) for now; imap-eval voxels records the built-ins")
        if args.bag is not None:
            recorder = _bag_recorder(args)  # checks OUT and the options before the episode runs
        out = Path(args.out or Path(args.runs_dir) / "replays" / args.scene)
        _check_out_dir(out)  # before the episode runs, not after it in the Rerun sink
        if not args.check and args.bag is None and ((not has_display()) if args.web is None else args.web):
            check_port_free(args.web_port, args.bind, "--web-port")  # not after a minute of recording
            check_port_free(args.grpc_port, args.bind, "--grpc-port")
        ckpt = None if args.checkpoint == "random" else _shipped(args.checkpoint)
        from imap.rl.record import record_episode

        with _sigterm_as_exit():
            args.file = str(record_episode(ckpt, args.scene, out, seed=args.seed, steps=args.steps,
                                           transforms=[recorder] if recorder is not None else (),
                                           progress=not args.no_progress))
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
    if not args.check:
        # this process holds torch, SAPIEN and the mapper (~1 GB resident): the viewer and the file
        # server run in a fresh process image instead (no heavy import), as `imap-replay FILE` would
        sys.stdout.flush()
        sys.stderr.flush()
        os.execv(sys.executable, [sys.executable, "-m", "imap.cli.replay", args.file, *_viewer_args(args)])
    return None


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if sum(map(bool, (args.latest, args.file, args.checkpoint))) != 1:
        raise SystemExit("imap-replay: give exactly one of a .rrd file, --latest or --policy (see imap-replay --help)")
    if args.bag is not None and not args.checkpoint:
        raise SystemExit("imap-replay: --bag exports a newly recorded episode: give --policy CKPT (or random) too")
    if args.checkpoint and _record_new(args) == 0:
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
    import tempfile

    tmp = None
    if not summary["complete"] and summary["readable_bytes"] < summary["file_bytes"]:
        tmp = tempfile.TemporaryDirectory(prefix="imap-replay-")
        print(f"imap-replay: {path} was cut short; opening its readable part (to step "
              f"{summary['steps'][1] if summary['steps'] else '?'})", flush=True)
        path = repaired_copy(path, tmp.name)

    web = (not has_display()) if args.web is None else args.web
    if web:
        check_port_free(args.web_port, args.bind, "--web-port")
        check_port_free(args.grpc_port, args.bind, "--grpc-port")
    cmd = viewer_command(path, web=web, web_port=args.web_port, grpc_port=args.grpc_port, bind=args.bind)
    server = None
    try:
        if web:
            host = "127.0.0.1" if args.bind in ("0.0.0.0", "::") else args.bind
            server = RecordingServer(path, args.bind, args.file_port, host=host)
            why = "" if args.web else " (no DISPLAY/WAYLAND_DISPLAY: no window can open)"
            print(f"imap-replay: serving {path} in the Rerun web viewer{why}.\n"
                  f"  Open:  {web_url(args.web_port, server.url, host)}\n"
                  f"  Remote machine? forward the ports: ssh -L {args.web_port}:localhost:{args.web_port} "
                  f"-L {server.port}:localhost:{server.port} <host>\n"
                  f"  Ctrl-C (or SIGTERM) stops the server.", flush=True)
        else:
            print(f"imap-replay: opening {path} in the Rerun viewer", flush=True)
        return run_viewer(cmd)
    finally:
        if server is not None:
            server.close()
        if tmp is not None:
            tmp.cleanup()


if __name__ == "__main__":
    sys.exit(main())
