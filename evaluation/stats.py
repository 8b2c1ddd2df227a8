"""Success-rate statistics: Wilson intervals for one policy, paired tests for two on the same seeds."""
from __future__ import annotations

import math
from dataclasses import dataclass

Z95 = 1.959963984540054  # two-sided 95% normal quantile


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (no continuity correction).

    Unlike the normal (Wald) interval it stays inside [0, 1] and is not degenerate at 0/n or n/n,
    which is where small evaluation runs usually are. n == 0 gives the uninformative (0, 1).
    """
    if n < 0 or not 0 <= successes <= n:
        raise ValueError(f"wilson_interval needs 0 <= successes <= n, got successes={successes}, n={n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = (z / (1 + z2 / n)) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass(frozen=True)
class PairedComparison:
    """Two policies on the same episode seeds: rate difference a - b, its 95% CI, McNemar p-value."""

    n: int  # seeds where both policies have a valid (non-error) episode
    a_successes: int
    b_successes: int
    only_a: int  # seeds where a succeeded and b failed
    only_b: int
    difference: float
    ci_low: float
    ci_high: float
    p_value: float

    @property
    def significant(self) -> bool:
        return self.p_value < 0.05


def mcnemar_exact_p(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar test: the discordant pairs are Binomial(only_a + only_b, 1/2) under H0."""
    m = only_a + only_b
    if m == 0:
        return 1.0
    k = min(only_a, only_b)
    tail = sum(math.comb(m, i) for i in range(k + 1)) / 2.0**m
    return min(1.0, 2.0 * tail)


def paired_difference_interval(both: int, only_a: int, only_b: int, neither: int) -> tuple[float, float]:
    """Newcombe's (1998, method 10) score interval for the difference of paired proportions.

    Built from the two Wilson intervals and the correlation of the pairs, so it behaves at 0 and 1
    where the Wald interval of paired differences collapses to a point.
    """
    n = both + only_a + only_b + neither
    if n == 0:
        return -1.0, 1.0
    p1, p2 = (both + only_a) / n, (both + only_b) / n
    l1, u1 = wilson_interval(both + only_a, n)
    l2, u2 = wilson_interval(both + only_b, n)
    denom = (both + only_a) * (only_b + neither) * (both + only_b) * (only_a + neither)
    cross = both * neither - only_a * only_b
    if cross > 0:  # Newcombe's correction: without it perfectly concordant pairs give a zero-width CI
        cross = max(cross - n / 2, 0.0)
    phi = cross / math.sqrt(denom) if denom > 0 else 0.0
    d = p1 - p2
    low = math.sqrt(max(0.0, (p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2) ** 2))
    high = math.sqrt(max(0.0, (u1 - p1) ** 2 - 2 * phi * (u1 - p1) * (p2 - l2) + (p2 - l2) ** 2))
    return max(-1.0, d - low), min(1.0, d + high)


def compare_paired(a: dict[int, bool], b: dict[int, bool]) -> PairedComparison:
    """Compare success-by-seed maps of two policies on the seeds both have."""
    seeds = sorted(set(a) & set(b))
    both = sum(a[s] and b[s] for s in seeds)
    only_a = sum(a[s] and not b[s] for s in seeds)
    only_b = sum(b[s] and not a[s] for s in seeds)
    neither = len(seeds) - both - only_a - only_b
    n = len(seeds)
    low, high = paired_difference_interval(both, only_a, only_b, neither)
    diff = (only_a - only_b) / n if n else 0.0
    return PairedComparison(
        n=n, a_successes=both + only_a, b_successes=both + only_b, only_a=only_a, only_b=only_b,
        difference=diff, ci_low=low, ci_high=high, p_value=mcnemar_exact_p(only_a, only_b),
    )
