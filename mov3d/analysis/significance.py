"""The statistics of success rates: pure functions of numbers (numpy / scipy), no files, no tables.

- ``wilson``: the 95 % Wilson score interval of one success rate k / n (episode noise);
- ``paired``: the paired comparison of per-seed values a_s, b_s (mean difference, t-interval, paired t-test);
- ``mcnemar``: the exact test of two policies' outcomes paired by episode (a policy against its own control on the
  same seeded episodes: discordant episodes only);
- ``t_power``, ``mdd``, ``seeds_needed``: the power of that paired t-test, the smallest true difference it
  detects with 80 % power (minimal detectable difference), and the seeds a given difference would need;
- ``sign_flip``: the exact permutation test of per-seed differences (its floor: 2 / 2^n, 0.25 at 3 seeds);
- ``bootstrap_episodes_seeds``: an interval that resamples the evaluation episodes (scenes) together with the
  training seeds — the seeds share their scenes, which the t-interval over seeds ignores.

Every table of ``mov3d.analysis.eval_tables`` and ``perturbation_tables`` computes its intervals and tests here.
"""

from __future__ import annotations

import math

import numpy as np


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate p = k / n:

        centre = (p + z^2 / 2n) / (1 + z^2 / n),
        half   = z sqrt(p (1 - p) / n + z^2 / 4n^2) / (1 + z^2 / n),

    clipped to [0, 1]; (0, 1) for n = 0."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, c - h), min(1.0, c + h)


def paired(a: np.ndarray, b: np.ndarray, alpha: float = 0.05, power: float = 0.8) -> dict:
    """Paired comparison of per-seed values a_s, b_s (same seeds, in order; [n] each): d_s = a_s - b_s,
    its mean, SD, the t-interval mean ± t(1 - alpha/2, n - 1) SD / sqrt(n), p of the two-sided paired t-test
    (``scipy.stats.ttest_rel``), the minimal detectable difference at ``power`` (``mdd``) and the seeds the
    observed difference would need (``seeds_needed``). Every d_s equal (coarse 25-episode rates): SD 0, no
    t-test (p = 1 for d = 0, else NaN)."""
    from scipy import stats

    d = np.asarray(a, np.float64) - np.asarray(b, np.float64)  # [n]
    n = len(d)
    mean, sd = float(d.mean()), float(d.std(ddof=1))
    tcrit = float(stats.t.ppf(1 - alpha / 2, n - 1))
    half = tcrit * sd / math.sqrt(n)
    if sd > 1e-9:
        p = float(stats.ttest_rel(a, b).pvalue)
    else:  # every seed differs by the same amount (25-episode rates are coarse): the t-test is undefined
        sd, half = 0.0, 0.0
        p = 1.0 if abs(mean) < 1e-9 else float("nan")
    return {"n": n, "mean": mean, "sd": sd, "ci_low": mean - half, "ci_high": mean + half, "p": p,
            "mdd": mdd(sd, n, alpha, power), "seeds_needed": seeds_needed(abs(mean), sd, alpha, power)}


def mcnemar(only_a: int, only_b: int) -> float:
    """Exact (binomial) McNemar test of outcomes paired by episode, two-sided: of the n = only_a + only_b
    discordant episodes (a succeeds and b fails, or the reverse), under H0 (a and b succeed equally often) each
    falls either way with probability 1/2, so

        p = min(1, 2 P[X <= min(only_a, only_b)]),   X ~ Binomial(n, 1/2);

    p = 1 without a discordant episode. The concordant episodes carry no information about the difference."""
    n, k = only_a + only_b, min(only_a, only_b)
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2 ** n  # P[X <= k], exact integers until the division
    return min(1.0, 2 * tail)


def t_power(delta: float, sd: float, n: int, alpha: float = 0.05) -> float:
    """Power of a two-sided one-sample (paired) t-test with n pairs when the true mean difference is delta:
    T = (Z + nc) / sqrt(V / df), Z ~ N(0, 1), V ~ chi2(df), df = n - 1, nc = delta sqrt(n) / sd, so
    P(|T| > t_crit) = E_V[Phi(nc - t_crit sqrt(V/df)) + Phi(-nc - t_crit sqrt(V/df))], integrated over V
    (scipy's noncentral t returns NaN at some df / nc, e.g. df = 1)."""
    from scipy import integrate, stats
    from scipy.special import ndtr

    if sd <= 0:
        return 1.0 if delta != 0 else alpha
    df, nc = n - 1, delta * math.sqrt(n) / sd
    tcrit = stats.t.ppf(1 - alpha / 2, df)
    log_norm = -(df / 2) * math.log(2.0) - math.lgamma(df / 2)  # chi2(df) density, in closed form: scipy.stats'
    # per-call overhead made each integral ~100x slower

    def f(v: float) -> float:
        s = tcrit * math.sqrt(v / df)
        chi2_pdf = math.exp(log_norm + (df / 2 - 1) * math.log(v) - v / 2)
        return (ndtr(nc - s) + ndtr(-nc - s)) * chi2_pdf

    lo, hi = stats.chi2.ppf([1e-12, 1 - 1e-12], df)
    return float(min(1.0, integrate.quad(f, lo, hi, limit=200, points=[float(df)])[0]))


def mdd(sd: float, n: int, alpha: float = 0.05, power: float = 0.8) -> float:
    """The minimal detectable difference: the smallest true mean difference delta a two-sided paired t-test
    with n pairs and SD ``sd`` detects with ``power`` (solves t_power(delta) = power by bracketing and Brent's
    method); NaN for n < 2, 0 for sd = 0."""
    from scipy.optimize import brentq

    if n < 2 or not np.isfinite(sd):
        return float("nan")
    if sd == 0:
        return 0.0
    hi = sd
    while t_power(hi, sd, n, alpha) < power:
        hi *= 2
    return float(brentq(lambda x: t_power(x, sd, n, alpha) - power, 0.0, hi, xtol=1e-10))


def seeds_needed(delta: float, sd: float, alpha: float = 0.05, power: float = 0.8, most: int = 10_000) -> int | None:
    """The fewest paired seeds that detect a true difference ``delta`` with ``power`` (None if > ``most``).

    Power grows with n (nc = delta sqrt(n) / sd grows, t_crit shrinks), so the answer is found by doubling and
    bisection: O(log n) power integrals rather than one per n (a linear scan took minutes for small deltas)."""
    if delta <= 0:
        return None
    detects = lambda n: t_power(delta, sd, n, alpha) >= power  # noqa: E731
    lo, hi = 1, 2  # invariant: lo does not detect (a test needs n >= 2), hi is the candidate
    while not detects(hi):
        if hi >= most:
            return None
        lo, hi = hi, min(2 * hi, most)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if detects(mid) else (mid, hi)
    return hi


def sign_flip(d: np.ndarray) -> dict:
    """The exact sign-flip (permutation) test of per-seed differences d_s [n], two-sided: under H0 (no difference)
    each d_s is as likely -d_s, so over the 2^n sign assignments

        p = #{signs: |mean(signs * d)| >= |mean(d)|} / 2^n;

    the floor — the smallest p any data can give — is 2 / 2^n (0.25 at 3 seeds: no 3-seed result reaches 0.05).
    -> {"p", "floor", "n"}; p = 1 for d all zero."""
    d = np.asarray(d, np.float64)
    n = len(d)
    if n == 0 or not np.any(d):
        return {"p": 1.0, "floor": 2.0 / 2 ** n if n else 1.0, "n": n}
    signs = 1 - 2 * ((np.arange(2 ** n)[:, None] >> np.arange(n)) & 1)  # [2^n, n] of +-1
    means = (signs * d).mean(axis=1)
    p = float(np.mean(np.abs(means) >= abs(d.mean()) - 1e-12))
    return {"p": p, "floor": 2.0 / 2 ** n, "n": n}


def bootstrap_episodes_seeds(a: np.ndarray, b: np.ndarray, draws: int = 10_000, seed: int = 0,
                             level: float = 0.95) -> dict:
    """A percentile bootstrap interval of mean(a - b) that resamples the evaluation episodes (the scenes) together
    with the training seeds: a, b [S, E] outcomes (1 / 0) of S seeds on the same E episodes (tasks' episodes laid
    side by side; a's seed s paired with b's seed s). Each draw takes S seeds with replacement and E episodes with
    replacement — the same episodes for every seed and both conditions, as every seed was evaluated on the same
    scenes — and averages a - b over them. Unlike the t-interval over seeds, it counts that the seeds share their
    scenes (a scene that is easy for one seed tends to be easy for all). -> {"mean", "ci_low", "ci_high", "draws"}."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    diff = a - b  # [S, E]
    S, E = diff.shape
    rng = np.random.default_rng([int(seed), S, E])
    out = np.empty(draws)
    for i in range(draws):
        rows = rng.integers(0, S, S)
        cols = rng.integers(0, E, E)
        out[i] = diff[np.ix_(rows, cols)].mean()
    tail = (1 - level) / 2
    return {"mean": float(diff.mean()), "ci_low": float(np.quantile(out, tail)),
            "ci_high": float(np.quantile(out, 1 - tail)), "draws": int(draws)}
