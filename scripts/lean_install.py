"""Install imap with its pinned dependencies, less what it never needs (issue 24's lean install).

    .venv/bin/python scripts/lean_install.py dev,dist      # what scripts/bootstrap.sh runs

pip cannot leave out or replace a dependency of a dependency, so this lets pip resolve the install
(``pip install --dry-run --report``), edits the resolved set, and installs that set with ``--no-deps``
(each file by the URL and hash pip resolved, so the indexes are read once):

- ``opencv-python`` (a requirement of SAPIEN, 287 MiB with its Qt and X11 libraries) is replaced by
  ``opencv-python-headless`` of the same version (172 MiB): the same ``cv2`` module without the GUI,
  all SAPIEN's sensors and imap's video writer use.
- Open3D's notebook and CLI extras (``ipywidgets``, ``nbformat``, ``configargparse`` and what only
  they pull: IPython, jedi, jupyter-core, ... 54 MiB) are left out: ``import open3d`` and every API imap
  uses work without them (tests/test_install.py). Dash and plotly stay: ``import open3d`` imports them.

``pip check`` then names what was left out (SAPIEN's ``opencv-python``; Open3D's three extras); nothing else differs from a plain
``pip install -e .[EXTRAS]``. ``pip install imap-mapping`` (no script) installs the full set.
"""

from __future__ import annotations

import importlib.metadata as md
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

try:
    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name
except ImportError:  # a new venv has no packaging yet: pip's own copy
    from pip._vendor.packaging.requirements import Requirement
    from pip._vendor.packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parent.parent
SWAP = {"opencv-python": "opencv-python-headless"}
DROP = {("open3d-cpu", "ipywidgets"), ("open3d-cpu", "nbformat"), ("open3d-cpu", "configargparse")}


def pip(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "pip", *args], check=True)


def resolved(extras: str) -> list[dict]:
    """pip's resolution of ``-e .[extras]`` against this venv: the distributions it would install."""
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "report.json"
        pip("install", "--quiet", "--dry-run", "--report", str(report), "-e", f"{ROOT}[{extras}]")
        return json.loads(report.read_text())["install"]


def requirements(name: str, report: dict[str, dict]) -> list[str]:
    """Requires-Dist of ``name``: the resolution's metadata, else the installed distribution's."""
    if name in report:
        return report[name]["metadata"].get("requires_dist", [])
    try:
        return md.distribution(name).requires or []
    except md.PackageNotFoundError:
        return []


def reachable(root: str, extras: tuple[str, ...], requires, swap: dict[str, str] | None = None,
              drop: set[tuple[str, str]] = DROP) -> set[str]:
    """Distributions reachable from ``root[extras]`` (markers evaluated for this platform).

    ``requires(name)`` gives a distribution's Requires-Dist lines, or None where it is absent (it is then
    not counted); ``drop`` edges are not followed; ``swap`` renames a dependency before it is walked.
    The one walk of the requirement graph: kept() below and scripts/install_size.py both use it.
    """
    swap = swap or {}
    seen: set[tuple[str, tuple[str, ...]]] = set()
    todo = [(canonicalize_name(root), extras)]
    while todo:
        name, ex = todo.pop()
        if (name, ex) in seen:
            continue
        lines = requires(name)
        if lines is None:
            continue
        seen.add((name, ex))
        for line in lines:
            req = Requirement(line)
            dep = canonicalize_name(req.name)
            if (name, dep) in drop:
                continue
            if req.marker is None or any(req.marker.evaluate({"extra": e}) for e in ("", *ex)):
                todo.append((swap.get(dep, dep), tuple(sorted(req.extras))))
    return {n for n, _ in seen}


def kept(extras: tuple[str, ...], report: dict[str, dict]) -> set[str]:
    """Distributions reachable from imap-mapping[extras] without the DROP edges (markers evaluated)."""
    return reachable("imap-mapping", extras, lambda name: requirements(name, report))


def main() -> None:
    extras = sys.argv[1] if len(sys.argv) > 1 else ""
    for old in SWAP:  # an older venv's full build owns the same cv2 directory: remove it first
        try:
            md.distribution(old)
        except md.PackageNotFoundError:
            continue
        pip("uninstall", "--quiet", "--yes", old)
    t0 = time.perf_counter()
    items = {canonicalize_name(i["metadata"]["name"]): i for i in resolved(extras)}
    t1 = time.perf_counter()
    keep = kept(tuple(e for e in extras.split(",") if e), items)
    args = []
    for name, item in sorted(items.items()):
        if name == "imap-mapping" or name not in keep:
            continue
        if name in SWAP:
            args.append(f"{SWAP[name]}=={item['metadata']['version']}")
        else:  # the file pip resolved, by its URL and hash: no second look-up on the indexes
            info = item["download_info"]
            digest = info.get("archive_info", {}).get("hash")
            args.append(info["url"] + (f"#{digest}" if digest else ""))
    left_out = sorted(set(items) - keep)
    print(f"[lean_install] {len(args)} distributions; left out: {', '.join(left_out) or 'none'}; "
          f"replaced: {', '.join(f'{a} by {b}' for a, b in SWAP.items() if a in items) or 'none'}", file=sys.stderr)
    if args:
        pip("install", "--quiet", "--no-deps", *args)
    pip("install", "--quiet", "--no-deps", "-e", f"{ROOT}[{extras}]" if extras else str(ROOT))
    print(f"[lean_install] resolution {t1 - t0:.0f} s, installation {time.perf_counter() - t1:.0f} s", file=sys.stderr)


if __name__ == "__main__":
    main()
