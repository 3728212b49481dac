"""The map's numbers do not move: observed voxels, completeness and the final per-object metrics of
fixed episodes are held identical to a stored reference (``tests/data/mapping_reference.npz``).

The episodes: the frontier policy on ``tiny_kitchen`` (it walks, looks at the counters and takes
and puts objects, so carried submaps move), 2 episodes side by side, with completeness every 20
steps and every object evaluated at the end; once in object mode (the default) and once in world
mode. Every speed change in the mapping path (integration, completeness, meshing, recording) must
leave these arrays bit-identical on the machine that recorded them (``python -m
tests.test_mapping_reference`` compares exactly); the test lets through the render noise of another
CPU's lavapipe (:func:`_within_render_noise`), which is far below what a mapping change does.

Regenerate the reference only when the *world* changes on purpose (scene layout, actions, render),
never to make a mapping change pass, and from a commit whose mapping code is known good::

    PYTHONPATH=$PWD python -m tests.test_mapping_reference --write

(it prints what changed against the stored file first). It was written before the speed work of
issue 11 (commit 798dcb5) and held identical after it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pytest

REFERENCE = Path(__file__).parent / "data" / "mapping_reference.npz"

#: name -> (mapping options, episodes, steps)
EPISODES = {"object": ({}, 2, 80), "world": ({"frame": "world"}, 1, 60)}


def _job(name: str, record_dir=None):
    from imap.eval.policies import resolve_policy
    from imap.eval.runner import Job

    options, episodes, steps = EPISODES[name]
    return Job(resolve_policy("frontier"), "tiny_kitchen", episodes, steps, seed=7, mapping=True,
               completeness_every=20, keep_points=("*objects",), config={"mapping": {"mapper": dict(options)}},
               record_dir=None if record_dir is None else str(record_dir))


def reference_arrays(name: str, record_dir=None) -> dict[str, np.ndarray]:
    """Run the fixed episodes ``name`` and return the arrays the reference holds."""
    from imap.eval.runner import run_job

    r = run_job(_job(name, record_dir))
    out = {"observed_voxels": r["observed_voxels"], "completeness": r["completeness"],
           "object_coverage": r["object_coverage"], "actions": r["actions"]}
    rows = [(e, oid, f["completeness"], f["accuracy"], f["observed_voxels"])
            for e, per in enumerate(r["final"]) for oid, f in sorted(per.items())]
    out["final"] = np.array(rows, np.float64)
    out["scene_metrics"] = np.array([[m["SC"], m["OQ"]] for m in r["scene_metrics"]], np.float64)
    return {f"{name}/{k}": np.asarray(v) for k, v in out.items()}


def _compare(got: dict, ref: dict, exact: bool = False) -> list[str]:
    """Differences between two reference dicts (empty if identical; without ``exact``, differences
    within :func:`_within_render_noise` are let through)."""
    bad = []
    for k in sorted(set(got) | set(ref)):
        if k not in got or k not in ref:
            bad.append(f"{k}: only in {'the run' if k in got else 'the reference'}")
            continue
        a, b = got[k], ref[k]
        if a.shape != b.shape or a.dtype != b.dtype:
            bad.append(f"{k}: {a.dtype}{a.shape} vs reference {b.dtype}{b.shape}")
        elif not np.array_equal(a, b, equal_nan=a.dtype.kind == "f"):
            diff = np.argwhere(~((a == b) | (np.isnan(a) & np.isnan(b)) if a.dtype.kind == "f" else a == b))
            i = tuple(diff[0])
            line = f"{k}: {len(diff)} entries differ, first at {i}: {a[i]!r} vs reference {b[i]!r}"
            if not exact and _within_render_noise(a, b, len(diff)):
                continue
            bad.append(line)
    return bad


def _within_render_noise(a: np.ndarray, b: np.ndarray, n_diff: int) -> bool:
    """Differences of the size another CPU's lavapipe build gives (measured 2026-12-21 on a second
    machine, same Mesa 25.0.7, at a commit whose mapping code was unchanged: 60 of the observed-voxel
    entries off by one, 20 completeness entries by 0.002, two final counts 42 vs 40): at most 2 % of
    the entries, each within 5 % (or 2 units) of the reference. A mapping bug moves far more."""
    fa, fb = a.astype(np.float64), b.astype(np.float64)
    ok = np.isclose(fa, fb, rtol=0.05, atol=2.0 if a.dtype.kind in "iu" else 0.01, equal_nan=True)
    return n_diff <= max(2, 0.02 * a.size) and bool(ok.all())


@pytest.mark.slow
@pytest.mark.parametrize("name", list(EPISODES))
def test_map_numbers_match_the_reference(name):
    ref = dict(np.load(REFERENCE))
    got = reference_arrays(name)
    bad = _compare(got, {k: v for k, v in ref.items() if k.startswith(name + "/")})
    assert not bad, "the map's numbers moved:\n" + "\n".join(bad)
    # and the reference is not trivially empty
    assert got[f"{name}/observed_voxels"][:, -1].sum() > 0
    assert np.isfinite(got[f"{name}/completeness"].astype(np.float32)).any()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="compare against / rewrite tests/data/mapping_reference.npz")
    p.add_argument("--write", action="store_true", help="rewrite the reference file")
    args = p.parse_args(argv)
    got = {}
    for name in EPISODES:
        got.update(reference_arrays(name))
    if REFERENCE.is_file():
        bad = _compare(got, dict(np.load(REFERENCE)), exact=True)
        print("identical to the stored reference" if not bad else "differences:\n  " + "\n  ".join(bad))
    if args.write:
        REFERENCE.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(REFERENCE, **got)
        print(f"wrote {REFERENCE} ({REFERENCE.stat().st_size / 1024:.1f} KiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
