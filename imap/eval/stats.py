"""Intervals for paired comparisons that respect how the evaluation is designed.

Every policy of an ``imap-eval`` run sees the same episodes (same evaluation seed, scene and episode
seeds), so two policies pair episode by episode. The episodes are not independent draws, though:
they are nested in kitchens (the episodes of one kitchen share its layout, and a policy that does
well in one layout does well in its every episode) and, for trained policies, in training seeds. An
interval that treats the ``kitchens x episodes`` differences as independent is too narrow.

* :func:`kitchen_clustered_difference`: the mean over kitchens of each kitchen's mean paired
  difference, with Student's t interval over the kitchens (``n_kitchens - 1`` degrees of freedom):
  the kitchen is the unit of replication, and the episodes only sharpen each kitchen's mean. With 5
  evaluation kitchens that is t(4) = 2.776: a claim needs a difference that holds across layouts,
  not only across the episodes of one. We use the t interval rather than a cluster bootstrap because
  with 5 clusters the bootstrap distribution has only 126 distinct means and its percentile interval
  is too narrow (it has no small-sample correction); the t interval on cluster means is the standard
  conservative choice for few clusters.
* :func:`seed_level_difference`: two policies given as several training seeds each (runs of the same
  config): the difference of the seed means (each the mean over every kitchen and episode that seed
  was evaluated on) with Welch's t interval over seeds — the seeds of two policies are independent
  trainings, not pairs.
* :func:`paired_difference`: the episode-level interval of earlier releases, kept beside the
  clustered one for comparison (it is what the clustered one corrects).
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from imap.stats import t975

def _interval(d: np.ndarray, df: float, se: float) -> list[float]:
    m, half = float(d.mean()), t975(df) * se
    return [m - half, m + half]


def paired_difference(a: dict, b: dict) -> dict | None:
    """``a - b`` per common episode (``{(scene, episode): value}``): mean, std, n and the 95 % t
    interval treating the episodes as independent. ``None`` with fewer than two common episodes."""
    common = sorted(set(a) & set(b))
    if len(common) < 2:
        return None
    d = np.array([a[k] - b[k] for k in common], np.float64)
    n = d.size
    return {"mean": float(d.mean()), "std": float(d.std(ddof=1)), "n": int(n),
            "ci95": _interval(d, n - 1, d.std(ddof=1) / np.sqrt(n)), "a_better": int((d > 0).sum())}


def kitchen_clustered_difference(a: dict, b: dict) -> dict | None:
    """``a - b`` with episodes clustered by kitchen: ``a``, ``b`` map ``(scene, episode)`` to a value.

    Returns the mean over kitchens of the per-kitchen mean difference, its 95 % t interval over
    kitchens, the number of kitchens and of episodes, the per-kitchen means and how many kitchens
    favour ``a``; ``None`` with fewer than two kitchens (no between-kitchen spread to estimate: the
    episode-level interval is all there is, and it says nothing about other layouts).
    """
    by_kitchen: dict[str, list[float]] = defaultdict(list)
    for key in sorted(set(a) & set(b)):
        by_kitchen[key[0]].append(a[key] - b[key])
    if len(by_kitchen) < 2:
        return None
    means = {k: float(np.mean(v)) for k, v in by_kitchen.items()}
    d = np.array(list(means.values()), np.float64)
    n = d.size
    return {"mean": float(d.mean()), "std_between_kitchens": float(d.std(ddof=1)), "kitchens": int(n),
            "episodes": int(sum(len(v) for v in by_kitchen.values())),
            "ci95": _interval(d, n - 1, d.std(ddof=1) / np.sqrt(n)), "a_better_kitchens": int((d > 0).sum()),
            "per_kitchen": means, "method": "kitchen-level t (mean of per-kitchen mean differences)"}


def seed_level_difference(a: dict, b: dict) -> dict | None:
    """``a - b`` for two policies trained with several seeds: ``a``, ``b`` map a seed (any label) to
    ``{(scene, episode): value}``. Each seed's mean over its episodes, then Welch's t interval of the
    difference of the means over seeds. ``None`` unless both have at least two seeds."""
    if len(a) < 2 or len(b) < 2:
        return None
    ma = np.array([np.mean(list(v.values())) for v in a.values()], np.float64)
    mb = np.array([np.mean(list(v.values())) for v in b.values()], np.float64)
    va, vb = ma.var(ddof=1) / ma.size, mb.var(ddof=1) / mb.size
    se = float(np.sqrt(va + vb))
    df = (va + vb) ** 2 / ((va ** 2 / (ma.size - 1)) + (vb ** 2 / (mb.size - 1))) if se > 0 else ma.size + mb.size - 2
    diff = float(ma.mean() - mb.mean())
    half = t975(df) * se
    return {"mean": diff, "seeds": [int(ma.size), int(mb.size)], "seed_means": [ma.tolist(), mb.tolist()],
            "ci95": [diff - half, diff + half], "df": float(df), "method": "Welch t over seed means"}


def shown(d: dict | None) -> str:
    """``"shown"`` when the 95 % interval excludes zero, ``"not shown"`` otherwise (or no interval)."""
    if not d:
        return "not shown"
    lo, hi = d["ci95"]
    return "shown" if lo > 0 or hi < 0 else "not shown"


def compare(by_episode: dict[str, dict[str, dict]], labels: list[str], families: dict[str, str] | None = None
            ) -> dict:
    """Every pair of ``labels`` on every metric of ``by_episode`` (``{metric: {label: {(scene, episode):
    value}}}``): the episode-level and the kitchen-clustered differences; and, for ``families`` (label
    -> family: the config name of a checkpoint's training, so that several seeds of one config form a
    family) with at least two members each, the seed-level differences between families."""
    out = {}
    for i, x in enumerate(labels):
        for y in labels[i + 1:]:
            out[f"{x} - {y}"] = {m: {"episodes": paired_difference(v[x], v[y]),
                                     "kitchens": kitchen_clustered_difference(v[x], v[y])}
                                 for m, v in by_episode.items() if x in v and y in v}
    fam: dict[str, list[str]] = defaultdict(list)
    for label in labels:
        if families and label in families:
            fam[families[label]].append(label)
    multi = [f for f, members in fam.items() if len(members) >= 2]
    for i, x in enumerate(multi):
        for y in multi[i + 1:]:
            out[f"[{x}] - [{y}] (seeds)"] = {m: {"seeds": seed_level_difference(
                {label: v[label] for label in fam[x]}, {label: v[label] for label in fam[y]})}
                for m, v in by_episode.items()}
    return out
