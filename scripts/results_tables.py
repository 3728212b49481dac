"""Print the markdown tables of docs/results.md from imap-eval output directories.

Usage: python scripts/results_tables.py runs/eval/coverage runs/eval/voxels runs/eval/occlusion ...
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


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
            f"per episode (mean ± std over episodes)\n\n" + "\n".join(rows) + actions(s))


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
    if s.get("paired"):
        rows += ["", "| paired difference (same episodes) | observed object voxels: mean [95 % CI] | episodes A > B | "
                 "completeness points: mean [95 % CI] |", "|---|---|---|---|"]
        for pair, m in s["paired"].items():
            v, c = m["observed_voxels"], m["completeness"]
            if v is None:
                continue
            rows.append(f"| {pair} | {v['mean']:+.0f} [{v['ci95'][0]:+.0f}, {v['ci95'][1]:+.0f}] | "
                        f"{v['a_better']} of {v['n']} | {100 * c['mean']:+.1f} [{100 * c['ci95'][0]:+.1f}, "
                        f"{100 * c['ci95'][1]:+.1f}] |")
    return (f"{len(s['scenes'])} scenes × {s['episodes_per_scene']} episodes × {s['steps']} steps, seed {s['seed']}, "
            f"{s['objects']}\n\n" + "\n".join(rows))


def occlusion(s: dict) -> str:
    rows = ["| policy | hidden: observed voxels | hidden: completeness % | episodes with a hidden object seen | "
            "hidden objects seen (of 4) | occluders taken (of 3) | shelf completeness % |", "|---|---|---|---|---|---|---|"]
    for label, p in s["policies"].items():
        rows.append(f"| {label} | {_ms(p['hidden_observed_voxels_final'], False)} | {_ms(p['hidden_completeness_final'])} | "
                    f"{100 * p['episodes_with_a_hidden_object_seen']:.0f} % | {p['hidden_objects_seen_mean']:.2f} | "
                    f"{p['occluders_taken_mean']:.2f} | {_ms(p['shelf_completeness_final'])} |")
    return (f"{', '.join(s['scenes'])} × {s['episodes_per_scene']} episodes × {s['steps']} steps, seed {s['seed']}\n\n"
            + "\n".join(rows))


def main(argv) -> None:
    for d in argv:
        s = json.loads((Path(d) / "summary.json").read_text())
        print(f"### {d} ({s['protocol']}, {s['wall_s']} s)\n")
        print({"coverage": coverage, "voxels": voxels, "occlusion": occlusion}[s["protocol"]](s))
        print()


if __name__ == "__main__":
    main(sys.argv[1:])
