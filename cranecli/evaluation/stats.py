"""Success-rate statistics whose unit of independence is the lift, and the training seed when pooled.

The repeats of one lift (world, task) differ only in the trucks' starting phases and the lidar noise,
and nearly always end alike (82% of the lifts of the committed hybrid reference end the same way in
all 10 repeats), so the trials are not independent draws: an interval over trials is several times
too narrow. Here a configuration's evaluation is a matrix of per-lift success rates, one row per
training seed, one column per lift, each lift labelled with its world set (its stratum). Intervals
come from a two-way bootstrap that resamples the seeds and, within each world set, the lifts: both
are random draws (another seed, other sites) that a claim must survive. Neither `scipy.stats.bootstrap`
nor rliable's stratified bootstrap resamples two crossed factors (rliable keeps its tasks fixed), so
the resampling is written here, vectorised; with one seed and one set it is the plain percentile
bootstrap over lifts, which the tests check against `scipy.stats.bootstrap`.

The paired comparison of two configurations on the same lifts: a bootstrap of the difference of their
pooled rates (lifts resampled jointly, each side's seeds independently) and a Wilcoxon signed-rank
test (`scipy.stats.wilcoxon`) on the per-lift differences of the seed-mean rates. Where both sides are
the same trainings evaluated two ways (a decision rule, the shield, the members of an ensemble: row i
of each matrix is one training), `same_trainings=True` draws the seeds once for both sides, so the
interval holds the variance of the per-training differences and not twice that of the trainings
themselves, which the independent draw adds and which such a comparison does not vary.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

LIFT = ["world_set", "world_id", "task_id"]
RESAMPLES = 10_000
CONFIDENCE = 0.95
BOOTSTRAP_SEED = 0  # fixed: the same tables give the same intervals


@dataclass(frozen=True)
class LiftMatrix:
    """Per-lift success rates of one configuration: rates[seed, lift], strata[lift] = world set."""

    rates: np.ndarray  # (seeds, lifts) in [0, 1]
    lifts: pd.DataFrame  # (lifts,) LIFT columns, sorted
    trials: int  # trials behind the matrix, all seeds

    @property
    def strata(self) -> np.ndarray:
        return self.lifts["world_set"].to_numpy()

    @property
    def success_rate(self) -> float:
        return float(self.rates.mean())

    @property
    def seed_rates(self) -> np.ndarray:
        return self.rates.mean(axis=1)


def lift_rates(trials: pd.DataFrame) -> pd.DataFrame:
    """One run's trials -> one row per lift: LIFT columns, `rate` (mean success), `n` (repeats)."""
    g = trials.groupby(LIFT, sort=True)["success"]
    return pd.DataFrame({"rate": g.mean(), "n": g.size()}).reset_index()


def lift_matrix(runs_trials: list[pd.DataFrame]) -> LiftMatrix:
    """Stack the per-lift rates of a configuration's seeds; every seed must cover the same lifts."""
    per = [lift_rates(t) for t in runs_trials]
    keys = per[0][LIFT]
    for p in per[1:]:
        if len(p) != len(keys) or not (p[LIFT].to_numpy() == keys.to_numpy()).all():
            raise ValueError("the seeds of a pooled configuration were evaluated on different lifts")
    rates = np.stack([p["rate"].to_numpy(dtype=np.float64) for p in per])
    return LiftMatrix(rates, keys.reset_index(drop=True), int(sum(len(t) for t in runs_trials)))


def _lift_weights(rng: np.random.Generator, strata: np.ndarray, resamples: int) -> np.ndarray:
    """(resamples, lifts) multiplicities of a bootstrap draw of the lifts within each stratum."""
    w = np.zeros((resamples, len(strata)))
    for s in pd.unique(strata):
        idx = np.flatnonzero(strata == s)
        w[:, idx] = rng.multinomial(len(idx), np.full(len(idx), 1.0 / len(idx)), size=resamples)
    return w / len(strata)


def _seed_means(rng: np.random.Generator, rates: np.ndarray, resamples: int) -> np.ndarray:
    """(resamples, lifts) per-lift means over a bootstrap draw of the seeds."""
    n = rates.shape[0]
    counts = rng.multinomial(n, np.full(n, 1.0 / n), size=resamples)  # (B, seeds)
    return counts @ rates / n


def _percentiles(draws: np.ndarray, confidence: float) -> tuple[float, float]:
    a = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(draws, [a, 1.0 - a])
    return float(lo), float(hi)


def bootstrap_interval(m: LiftMatrix, resamples: int = RESAMPLES, confidence: float = CONFIDENCE,
                       seed: int = BOOTSTRAP_SEED) -> tuple[float, float]:
    """Percentile interval of the pooled success rate over seeds x lifts (stratified by world set)."""
    rng = np.random.default_rng(seed)
    draws = (_seed_means(rng, m.rates, resamples) * _lift_weights(rng, m.strata, resamples)).sum(axis=1)
    return _percentiles(draws, confidence)


@dataclass(frozen=True)
class PairedTest:
    difference: float  # success rate of `other` minus `reference`
    ci95_low: float
    ci95_high: float
    wilcoxon_p: float  # signed-rank test over lifts of the seed-mean rate differences
    lifts_better: int  # lifts where `other`'s seed-mean rate is higher
    lifts_worse: int


def paired_test(reference: LiftMatrix, other: LiftMatrix, resamples: int = RESAMPLES,
                confidence: float = CONFIDENCE, seed: int = BOOTSTRAP_SEED,
                same_trainings: bool = False) -> PairedTest:
    """Compare two configurations on the same lifts (see the module docstring); `same_trainings`:
    row i of both matrices is one training, so the seeds are resampled jointly."""
    from scipy.stats import wilcoxon

    if not (reference.lifts.to_numpy() == other.lifts.to_numpy()).all():
        raise ValueError("paired comparison needs the same lifts on both sides")
    if same_trainings and reference.rates.shape != other.rates.shape:
        raise ValueError("a comparison of the same trainings needs one row per training on both sides")
    rng = np.random.default_rng(seed)
    w = _lift_weights(rng, reference.strata, resamples)
    if same_trainings:
        delta = _seed_means(rng, other.rates - reference.rates, resamples)
    else:
        delta = _seed_means(rng, other.rates, resamples) - _seed_means(rng, reference.rates, resamples)
    draws = (delta * w).sum(axis=1)
    lo, hi = _percentiles(draws, confidence)
    d = other.rates.mean(axis=0) - reference.rates.mean(axis=0)
    nonzero = d[np.abs(d) > 1e-12]
    p = 1.0 if nonzero.size == 0 else float(wilcoxon(nonzero).pvalue)
    return PairedTest(float(d.mean()), lo, hi, p, int((d > 1e-12).sum()), int((d < -1e-12).sum()))


def agreement(trials: pd.DataFrame) -> float:
    """Share of lifts whose repeats all end alike (all reached or none): why trials are not the unit."""
    r = lift_rates(trials)
    multi = r[r["n"] > 1]
    return float(((multi["rate"] == 0) | (multi["rate"] == 1)).mean()) if len(multi) else float("nan")
