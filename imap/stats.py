"""Student's t quantiles and the cluster-level interval, for every layer that reports a measured rate
(:mod:`imap.eval.stats` builds its paired comparisons on them; :mod:`imap.rl.affordance` uses them
for the affordance model's success rates by kitchen). numpy only: a foundation."""

from __future__ import annotations

import numpy as np

# two-sided 95 % quantiles of Student's t for 1..30 degrees of freedom (beyond: the normal's 1.96)
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145,
         2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048,
         2.045, 2.042)


def t975(df: float) -> float:
    """The two-sided 95 % quantile of Student's t with ``df`` degrees of freedom (non-integer ``df``,
    as Welch's, rounds down: conservative)."""
    k = int(np.floor(df))
    if k < 1:
        raise ValueError(f"a t interval needs at least 1 degree of freedom, got {df}")
    return _T975[k - 1] if k <= len(_T975) else 1.96


def cluster_interval(cluster_means) -> dict | None:
    """Mean of per-cluster values (e.g. one per kitchen) with the 95 % t interval over clusters
    (``n - 1`` degrees of freedom); ``None`` with fewer than two clusters."""
    d = np.asarray([v for v in cluster_means if np.isfinite(v)], np.float64)
    if d.size < 2:
        return None
    half = t975(d.size - 1) * d.std(ddof=1) / np.sqrt(d.size)
    return {"mean": float(d.mean()), "ci95": [float(d.mean() - half), float(d.mean() + half)], "clusters": int(d.size)}
