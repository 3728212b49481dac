"""The map from a segmentation network against the map from the simulator's masks, on the same
episodes (issue 26, item 5):

    python scripts/compare_segmentation.py GT_DIR LEARNED_DIR [--categories Bowl Cup ...] [--json OUT]

GT_DIR and LEARNED_DIR are two ``imap-eval voxels`` outputs of the same policies, kitchens, episodes
and seeds, one with ``mapping.segmentation: gt`` and one with ``learned`` (both in the world frame).
Their ``voxels_objects.csv`` rows are paired by (policy, kitchen, episode, object); for each policy
the final completeness and accuracy of every movable object (of ``--categories``, default all) in
both, and the difference learned - gt with its 95 % t interval over kitchens (each kitchen's mean
over its episodes and objects: the kitchen is the unit of replication). Accuracy is compared over the
objects both maps hold (an object never mapped has none).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from imap.stats import cluster_interval  # noqa: E402


def _rows(d: Path) -> dict[tuple, dict]:
    p = d / "voxels_objects.csv"
    if not p.is_file():
        raise SystemExit(f"compare_segmentation: no voxels_objects.csv in {d} (an imap-eval voxels output)")
    with p.open() as f:
        return {(r["policy"], r["scene"], r["episode"], r["object"]): r for r in csv.DictReader(f)}


def compare(gt_dir: Path, learned_dir: Path, categories: list[str] | None = None) -> dict:
    gt, learned = _rows(gt_dir), _rows(learned_dir)
    keys = sorted(set(gt) & set(learned))
    if not keys:
        raise SystemExit("compare_segmentation: the two outputs share no (policy, kitchen, episode, object)")
    if len(keys) != len(gt) or len(keys) != len(learned):
        print(f"compare_segmentation: pairing {len(keys)} rows ({len(gt)} and {len(learned)} in the two outputs)")
    out = {}
    for policy in sorted({k[0] for k in keys}):
        per: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
        for k in keys:
            if k[0] != policy or (categories and gt[k]["category"] not in categories):
                continue
            g, s = gt[k], learned[k]
            per[k[1]]["gt_c"].append(float(g["completeness"]))
            per[k[1]]["seg_c"].append(float(s["completeness"]))
            if int(g["observed_voxels"]) > 0 and int(s["observed_voxels"]) > 0:
                per[k[1]]["gt_a"].append(float(g["accuracy"]))
                per[k[1]]["seg_a"].append(float(s["accuracy"]))
            per[k[1]]["missed"].append(int(g["observed_voxels"]) > 0 and int(s["observed_voxels"]) == 0)

        def mean(xs):
            return sum(xs) / len(xs) if xs else float("nan")

        kitchens = sorted(per)
        out[policy] = {
            "kitchens": len(kitchens), "objects": sum(len(per[k]["gt_c"]) for k in kitchens),
            "completeness_gt": mean([mean(per[k]["gt_c"]) for k in kitchens]),
            "completeness_learned": mean([mean(per[k]["seg_c"]) for k in kitchens]),
            "completeness_learned_minus_gt": cluster_interval(
                [mean(per[k]["seg_c"]) - mean(per[k]["gt_c"]) for k in kitchens]),
            "accuracy_gt": mean([mean(per[k]["gt_a"]) for k in kitchens if per[k]["gt_a"]]),
            "accuracy_learned": mean([mean(per[k]["seg_a"]) for k in kitchens if per[k]["seg_a"]]),
            "accuracy_learned_minus_gt": cluster_interval(
                [mean(per[k]["seg_a"]) - mean(per[k]["gt_a"]) for k in kitchens if per[k]["seg_a"]]),
            "mapped_by_gt_not_by_learned": mean([mean(per[k]["missed"]) for k in kitchens]),
        }
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("gt", type=Path)
    p.add_argument("learned", type=Path)
    p.add_argument("--categories", nargs="*", default=None)
    p.add_argument("--json", type=Path, default=None)
    a = p.parse_args()
    res = compare(a.gt, a.learned, a.categories)
    for policy, r in res.items():
        print(f"{policy}: {r['objects']} objects in {r['kitchens']} kitchens")
        for what in ("completeness", "accuracy"):
            d = r[f"{what}_learned_minus_gt"]
            ci = "no interval" if d is None else f"{d['mean']:+.3f} [{d['ci95'][0]:+.3f}, {d['ci95'][1]:+.3f}]"
            print(f"  {what:12s} gt masks {r[f'{what}_gt']:.3f}  learned {r[f'{what}_learned']:.3f}  learned - gt {ci}")
        print(f"  objects the gt-mask map holds and the learned one does not: {r['mapped_by_gt_not_by_learned']:.3f}")
    if a.json is not None:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
