"""Installed size of imap and its dependencies, per extra (issue 24's lean-install target).

    .venv/bin/python scripts/install_size.py

Sums the files of every distribution reachable from ``imap``'s requirements (with the named extra)
in the running environment, so one venv with every extra answers for each install; prints the
largest distributions too. The requirements are walked as scripts/lean_install.py installs them
(its SWAP replaces a distribution, its DROP edges are not followed). ``du -sh .venv`` is the whole venv (pip, caches, the test extras).
"""

from __future__ import annotations

import importlib.metadata as md
import os

from packaging.utils import canonicalize_name

from lean_install import DROP, SWAP, reachable

DISTS = {canonicalize_name(d.metadata["Name"]): d for d in md.distributions()}
# a venv of scripts/lean_install.py (bootstrap.sh) holds the SWAP targets; a plain `pip install` the originals
LEAN = all(t in DISTS for t in SWAP.values())


def size_bytes(name: str) -> int:
    d = DISTS.get(name)
    total = 0
    for f in (d.files or []) if d is not None else []:
        try:
            total += os.path.getsize(d.locate_file(f))
        except OSError:
            pass
    return total


def closure(root: str, extras: tuple[str, ...] = ()) -> set[str]:
    """Distributions ``root[extras]`` installs here (markers evaluated for this platform)."""
    return reachable(root, extras, lambda name: (DISTS[name].requires or []) if name in DISTS else None,
                     swap=SWAP if LEAN else None, drop=DROP if LEAN else set())


def main() -> None:
    root = next(n for n in ("imap-mapping", "imap") if n in DISTS)
    print("installed by", "scripts/lean_install.py (bootstrap.sh)" if LEAN else "a plain pip install")
    extras = tuple(DISTS[root].metadata.get_all("Provides-Extra") or ())
    for ex in [(), *[(e,) for e in extras]]:
        names = closure(root, ex)
        gib = sum(size_bytes(n) for n in names) / 2**30
        print(f"{root}{'[' + ex[0] + ']' if ex else '':<14} {gib:5.2f} GiB  {len(names)} distributions")
    print("largest (MiB):", ", ".join(f"{n} {size_bytes(n) / 2**20:.0f}"
                                      for n in sorted(closure(root), key=size_bytes, reverse=True)[:8]))


if __name__ == "__main__":
    main()
