"""scripts/results_tables.py, the tables of docs/results.md: the seed-level rows of two families."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))

import results_tables  # noqa: E402

from imap.eval.stats import compare  # noqa: E402


def test_two_families_of_two_seeds_get_a_seed_level_row_with_their_seed_means():
    eps = [(f"k{k}", e) for k in range(3) for e in range(2)]
    value = {"a_s0": 0.70, "a_s1": 0.72, "b_s0": 0.60, "b_s1": 0.66}
    by_episode = {"completeness": {label: {ep: v + 0.01 * i for i, ep in enumerate(eps)} for label, v in value.items()}}
    families = {"a_s0": "a#1", "a_s1": "a#1", "b_s0": "b#2", "b_s1": "b#2"}
    rows = results_tables.paired({"paired": compare(by_episode, list(value), families)},
                                 {"completeness": ("completeness points", 100, 1)})
    seed_rows = [r for r in rows if r.startswith("| [a#1] - [b#2] (seeds)")]
    assert len(seed_rows) == 1 and "| +8.0 [" in seed_rows[0] and "| 2 vs 2 |" in seed_rows[0]
    assert "72.5, 74.5 / 62.5, 68.5" in seed_rows[0]
