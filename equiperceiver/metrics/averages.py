"""Per-image metric rows -> one number per metric."""

from __future__ import annotations

from collections import defaultdict


def mean_metrics(rows: list[dict[str, float]]) -> dict[str, float]:
    """Average per-image metric dicts (NaN rows, e.g. images without valid GT, are skipped per key)."""
    sums, counts = defaultdict(float), defaultdict(int)
    for row in rows:
        for k, v in row.items():
            if v == v:  # not NaN
                sums[k] += float(v)
                counts[k] += 1
    return {k: sums[k] / counts[k] for k in sums}
