"""Print the markdown tables of docs/results.md from imap-eval output directories.

Usage: python scripts/results_tables.py runs/eval/coverage runs/eval/voxels runs/eval/occlusion ...
       python scripts/results_tables.py --categories Bowl Cup Mug Pan Plate Pot -- runs/eval/voxels ...

Every paired difference is shown with its kitchen-clustered 95 % interval (imap.eval.stats) and
"shown" / "not shown". ``--categories``: for voxels runs, also the mean final completeness over the
objects of those categories per episode (from ``voxels_objects.csv``), paired and clustered alike —
the pre-registered secondary measure of docs/evaluation.md.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

from imap.eval.stats import kitchen_clustered_difference, paired_difference, shown


def _ms(st: dict, pct: bool = True) -> str:
    if pct:
        return f"{100 * st['mean']:.1f} ± {100 * st['std']:.1f}"
    return f"{st['mean']:.0f} ± {st['std']:.0f}"


def _frames(p: dict) -> str:
    ck = p.get("checkpoint")
    return f"{ck['frames']:,}" if ck else "—"


def coverage(s: dict) -> str:
    T = s["steps"]
    marks = [m for m in (400, T) if f"OC@{m}" in next(iter(s["policies"].values()))]
    head = "| policy | frames trained | " + " | ".join(f"OC@{m} % | PC@{m} %" for m in marks) + " |"
    rows = [head, "|" + "---|" * (2 + 2 * len(marks))]
    for label, p in s["policies"].items():
        rows.append(f"| {label} | {_frames(p)} | " + " | ".join(f"{_ms(p[f'OC@{m}'])} | {_ms(p[f'PC@{m}'])}"
                                                          for m in marks) + " |")
    return (f"{len(s['scenes'])} scenes × {s['episodes_per_scene']} episodes × {T} steps, seed {s['seed']}; "
            f"reachable cells {s['reachable_cells_mean']:.0f}, interactable objects {s['interactable_objects_mean']:.1f} "
            f"per episode (mean ± std over episodes)\n\n" + "\n".join(
                rows + paired(s, {f"OC@{T}": (f"OC@{T} points", 100, 1), f"PC@{T}": (f"PC@{T} points", 100, 1)}))
            + actions(s))


def actions(s: dict) -> str:
    """What each policy did with its actions (imap.eval.actions), where the summary has it."""
    pct = lambda v: "—" if v != v else f"{100 * v:.1f}"  # noqa: E731 (nan -> dash)
    num = lambda v: "—" if v != v else f"{v:.1f}"  # noqa: E731
    rows = ["| policy | move_ahead % | look_down % | take feasible % | P(take \\| feasible) % | "
            "P(take \\| not feasible) % | put feasible % | P(put \\| feasible) % | takes per episode | "
            "objects taken per episode | takes per object |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for label, p in s["policies"].items():
        a = p.get("actions")
        if not a:
            continue
        t, u = a.get("take", {}), a.get("put", {})
        g = lambda d, k: pct(d.get(k, float("nan")))  # noqa: E731
        n = lambda d, k: num(d.get(k, float("nan")))  # noqa: E731
        rows.append(f"| {label} | {pct(a['chosen']['move_ahead'])} | {pct(a['chosen']['look_down'])} | "
                    f"{g(t, 'feasible')} | {g(t, 'chosen_if_feasible')} | {g(t, 'chosen_if_infeasible')} | "
                    f"{g(u, 'feasible')} | {g(u, 'chosen_if_feasible')} | {n(t, 'successes_per_episode')} | "
                    f"{n(t, 'objects_per_episode')} | {n(t, 'per_object')} |")
    return "\n\nActions (share of all steps; feasible = the action mask says it would succeed):\n\n" + "\n".join(rows) \
        if len(rows) > 2 else ""


def voxels(s: dict) -> str:
    rows = ["| policy | observed object voxels | mean object completeness % | objects observed % | objects taken % | SC % | OQ % |",
            "|---|---|---|---|---|---|---|"]
    for label, p in s["policies"].items():
        rows.append(f"| {label} | {_ms(p['observed_voxels_final'], False)} | {_ms(p['completeness_final'])} | "
                    f"{100 * p['objects_observed_fraction']:.0f} | {100 * p['objects_interacted_fraction']:.0f} | "
                    f"{_ms(p['SC'])} | {_ms(p['OQ'])} |")
    rows += paired(s, {"observed_voxels": ("observed object voxels", 1, 0), "completeness": ("completeness points", 100, 1)})
    return (f"{len(s['scenes'])} scenes × {s['episodes_per_scene']} episodes × {s['steps']} steps, seed {s['seed']}, "
            f"{s['objects']}\n\n" + "\n".join(rows)) + actions(s)  # takes per distinct object among them


def _ci(d: dict, k: float, nd: int) -> str:
    return f"{k * d['mean']:+.{nd}f} [{k * d['ci95'][0]:+.{nd}f}, {k * d['ci95'][1]:+.{nd}f}]"


def paired(s: dict, metrics: dict) -> list[str]:
    """Rows of the paired differences: kitchen-clustered interval (and the episode-level one beside it)."""
    pairs = s.get("paired") or {}
    if not pairs:
        return []
    rows = ["", "| paired difference (same episodes) | measure | mean [kitchen-clustered 95 % CI] | kitchens A > B | "
            "episode-level 95 % CI (too narrow) | |", "|---|---|---|---|---|---|"]
    for pair, ms in pairs.items():
        for m, (name, k, nd) in metrics.items():
            d = ms.get(m) or {}
            kc, ep = d.get("kitchens"), d.get("episodes")
            if kc is None and ep is None:
                continue
            won = f"{kc['a_better_kitchens']} of {kc['kitchens']}" if kc else "—"
            rows.append(f"| {pair} | {name} | {_ci(kc, k, nd) if kc else '—'} | {won} | "
                        f"{_ci(ep, k, nd) if ep else '—'} | {shown(kc)} |")
    seeds = [(pair, m, ms[m]["seeds"]) for pair, ms in pairs.items() for m in metrics
             if (ms.get(m) or {}).get("seeds")]
    if seeds:  # two families of checkpoints (seeds of one config each): Welch's t over the seed means
        rows += ["", "| seed-level difference (families) | measure | mean [95 % CI, Welch over seed means] | seeds | "
                 "seed means | df | |", "|---|---|---|---|---|---|---|"]
        for pair, m, d in seeds:
            name, k, nd = metrics[m]
            means = " / ".join(", ".join(f"{k * x:.{nd}f}" for x in side) for side in d["seed_means"])
            rows.append(f"| {pair} | {name} | {_ci(d, k, nd)} | {d['seeds'][0]} vs {d['seeds'][1]} | {means} | "
                        f"{d['df']:.1f} | {shown(d)} |")
    return rows


def categories(d: Path, cats: list[str]) -> str:
    """The secondary measure: mean final completeness over the objects of ``cats``, per episode, paired."""
    want = {c.lower() for c in cats}
    per: dict[str, dict] = {}
    with open(d / "voxels_objects.csv") as f:
        for r in csv.DictReader(f):
            if r["category"].lower() in want:
                per.setdefault(r["policy"], {}).setdefault((r["scene"], int(r["episode"])), []).append(
                    float(r["completeness"]))
    means = {p: {k: sum(v) / len(v) for k, v in e.items()} for p, e in per.items()}
    labels = list(means)
    rows = [f"Objects of {', '.join(cats)}: " + "; ".join(
        f"{p} {100 * sum(m.values()) / len(m):.1f} % mean completeness ({sum(len(v) for v in per[p].values())} "
        f"object-episodes)" for p, m in means.items()), "",
        "| paired difference | completeness points: mean [kitchen-clustered 95 % CI] | episode-level CI | |",
        "|---|---|---|---|"]
    for i, a in enumerate(labels):
        for b in labels[i + 1:]:
            kc, ep = kitchen_clustered_difference(means[a], means[b]), paired_difference(means[a], means[b])
            rows.append(f"| {a} - {b} | {_ci(kc, 100, 1) if kc else '—'} | {_ci(ep, 100, 1) if ep else '—'} | "
                        f"{shown(kc)} |")
    return "\n".join(rows)


def objects_paired(d: Path) -> str:
    """For a voxels run whose summary predates ``paired`` with clusters: the primary measures per
    episode from ``voxels_objects.csv`` (observed object voxels summed, completeness averaged over the
    episode's objects), every pair of policies, kitchen-clustered."""
    vox: dict[str, dict] = {}
    comp: dict[str, dict] = {}
    with open(d / "voxels_objects.csv") as f:
        for r in csv.DictReader(f):
            k = (r["scene"], int(r["episode"]))
            vox.setdefault(r["policy"], {}).setdefault(k, []).append(float(r["observed_voxels"]))
            comp.setdefault(r["policy"], {}).setdefault(k, []).append(float(r["completeness"]))
    v = {p: {k: sum(x) for k, x in e.items()} for p, e in vox.items()}
    c = {p: {k: sum(x) / len(x) for k, x in e.items()} for p, e in comp.items()}
    labels = list(v)
    rows = ["| paired difference (from voxels_objects.csv) | observed object voxels [kitchen-clustered 95 % CI] | "
            "completeness points [kitchen-clustered 95 % CI] | kitchens | |", "|---|---|---|---|---|"]
    for i, a in enumerate(labels):
        for b in labels[i + 1:]:
            kv, kc = kitchen_clustered_difference(v[a], v[b]), kitchen_clustered_difference(c[a], c[b])
            both = "shown" if shown(kv) == shown(kc) == "shown" else "not shown"
            rows.append(f"| {a} − {b} | {_ci(kv, 1, 0) if kv else '—'} | {_ci(kc, 100, 1) if kc else '—'} | "
                        f"{kv['kitchens'] if kv else '—'} | {both} |")
    return "\n".join(rows)


def ceiling(s: dict) -> str:
    rows = ["| scene | looking % | interaction % | looking @1 cm | interaction @1 cm | looking @2 cm | "
            "interaction @2 cm | raw ray share: looking / interaction |", "|---|---|---|---|---|---|---|---|"]
    for sc, v in s["per_scene"].items():
        rows.append(f"| {sc} | {100 * v['looking_ceiling']:.1f} | {100 * v['interaction_ceiling']:.1f} | "
                    f"{100 * v['looking_at_1cm']:.1f} | {100 * v['interaction_at_1cm']:.1f} | "
                    f"{100 * v['looking_at_2cm']:.1f} | {100 * v['interaction_at_2cm']:.1f} | "
                    f"{100 * v['raw_looking']:.1f} / {100 * v['raw_interaction']:.1f} |")
    t = s["at_thresholds"]
    rows.append(f"| **all** | **{100 * s['looking_ceiling']:.1f}** | **{100 * s['interaction_ceiling']:.1f}** | "
                f"{100 * t['1cm']['looking']:.1f} | {100 * t['1cm']['interaction']:.1f} | {100 * t['2cm']['looking']:.1f} | "
                f"{100 * t['2cm']['interaction']:.1f} | {100 * s['raw']['looking']:.1f} / {100 * s['raw']['interaction']:.1f} |")
    g = s.get("gap")
    gap = f"gap interaction − looking {_ci(g, 100, 1)} points (kitchen-clustered 95 % CI, {g['kitchens']} kitchens)" if g else ""
    return (f"{len(s['scenes'])} scenes × {s['episodes_per_scene']} episodes, seed {s['seed']}, world {s['world']}, "
            f"threshold {100 * s['threshold_m']:.0f} cm, {s['objects']} object-episodes; {gap}; "
            f"{s['cpu_s_per_episode']['mean']:.1f} s (max {s['cpu_s_per_episode']['max']:.1f} s) of one core per "
            f"kitchen episode\n\n" + "\n".join(rows))


def occlusion(s: dict) -> str:
    rows = ["| policy | hidden: observed voxels | hidden: completeness % | episodes with a hidden object seen | "
            "hidden objects seen (of 4) | occluders taken (of 3) | shelf completeness % |", "|---|---|---|---|---|---|---|"]
    for label, p in s["policies"].items():
        rows.append(f"| {label} | {_ms(p['hidden_observed_voxels_final'], False)} | {_ms(p['hidden_completeness_final'])} | "
                    f"{100 * p['episodes_with_a_hidden_object_seen']:.0f} % | {p['hidden_objects_seen_mean']:.2f} | "
                    f"{p['occluders_taken_mean']:.2f} | {_ms(p['shelf_completeness_final'])} |")
    rows += paired(s, {"hidden_voxels": ("hidden voxels", 1, 0), "hidden_completeness": ("hidden completeness points", 100, 1)})
    return (f"{', '.join(s['scenes'])} × {s['episodes_per_scene']} episodes × {s['steps']} steps, seed {s['seed']}\n\n"
            + "\n".join(rows))


def main(argv) -> None:
    cats: list[str] = []
    if argv[:1] == ["--categories"]:
        if "--" not in argv:
            sys.exit("results_tables.py: --categories NAME ... -- DIR ...")
        k = argv.index("--")
        cats, argv = argv[1:k], argv[k + 1:]
    if not argv or argv[0] in ("-h", "--help"):
        sys.exit(__doc__.split("\n\n")[1])
    for d in argv:
        if not (Path(d) / "summary.json").is_file():
            sys.exit(f"results_tables.py: {d} holds no summary.json: give imap-eval output directories")
    for d in argv:
        s = json.loads((Path(d) / "summary.json").read_text())
        print(f"### {d} ({s['protocol']}, {s['wall_s']} s)\n")
        print({"coverage": coverage, "voxels": voxels, "occlusion": occlusion, "ceiling": ceiling}[s["protocol"]](s))
        clustered = any(isinstance(m, dict) and "kitchens" in m
                        for ms in (s.get("paired") or {}).values() for m in ms.values())
        if s["protocol"] == "voxels" and not clustered:  # an older run: recompute from its objects
            print()
            print(objects_paired(Path(d)))
        if cats and s["protocol"] == "voxels":
            print()
            print(categories(Path(d), cats))
        print()


if __name__ == "__main__":
    main(sys.argv[1:])
