"""Statistics of a multi-seed RL evaluation, as the field reports them.

Scores are costs (∫V dt [J s], lower is better), arranged as ``(runs, episodes)``
matrices whose columns are the same held-out episodes (seeds) for every policy, so that
policies are compared episode by episode. A deterministic policy (the expert, the
oracle, a constant residual) has one row.

Following Agarwal et al. (NeurIPS 2021, *Deep RL at the edge of the statistical
precipice*) and their ``rliable`` package (which does the bootstrap here):

* :func:`iqm`: the interquartile mean over runs × episodes (25 % trimmed mean);
* :func:`interval`: a statistic and its percentile stratified-bootstrap interval, the
  runs resampled within each episode (rliable's ``StratifiedBootstrap``). A one-row
  matrix has no run variance: its interval is the point itself;
* :func:`probability_of_improvement`: P(X better than Y), a Mann–Whitney U per episode
  averaged over episodes, with an independent stratified bootstrap of X and Y;
* :func:`gap_closed`: the fraction of the expert–oracle gap closed, from IQMs;
* :func:`geometric_mean_ratio`: the geometric mean of ∫V(X)/∫V(reference) per episode;
* :func:`performance_profile`: the fraction of runs × episodes with a cost ≤ τ.
"""

from __future__ import annotations

import contextlib
import warnings

import numpy as np

_INSTALL_HINT = ('the campaign statistics need rliable: python -m pip install -e ".[campaign]" '
                 '(rliable 1.2 with pandas < 3: arch 7.2, which rliable imports, fails on '
                 'pandas 3)')


class StatsError(ValueError):
    """Scores that the statistics cannot use (the message says what and how to fix it)."""


def _rliable():
    try:
        from rliable import library, metrics
    except (ImportError, TypeError) as exc:  # arch on pandas 3 raises TypeError on import
        raise ImportError(f"{_INSTALL_HINT} ({type(exc).__name__}: {exc}).") from exc
    return library, metrics


@contextlib.contextmanager
def _seeded(seed: int):
    """rliable 1.2's StratifiedBootstrap draws from NumPy's global generator (it ignores
    ``random_state``): seed it for the bootstrap, and restore its state afterwards."""
    state = np.random.get_state()
    np.random.seed(int(seed))
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", "random_state is deprecated", FutureWarning)
            yield np.random.RandomState(int(seed))
    finally:
        np.random.set_state(state)


def as_matrix(scores, name: str = "scores") -> np.ndarray:
    """``scores`` as a finite ``(runs, episodes)`` float matrix (a 1-D array is one run)."""
    x = np.asarray(scores, float)
    if x.ndim == 1:
        x = x[None, :]
    if x.ndim != 2 or x.size == 0:
        raise StatsError(f"{name} must be a (runs, episodes) matrix, got shape "
                         f"{np.shape(scores)}.")
    if not np.all(np.isfinite(x)):
        raise StatsError(f"{name} has non-finite entries ({int(np.sum(~np.isfinite(x)))} of "
                         f"{x.size}): a failed episode must be scored with a finite cost.")
    return x


def _same_episodes(a: np.ndarray, b: np.ndarray, what: str) -> None:
    if a.shape[1] != b.shape[1]:
        raise StatsError(f"{what}: the two score matrices must hold the same episodes "
                         f"(columns), got {a.shape[1]} and {b.shape[1]}.")


def iqm(scores) -> float:
    """Interquartile mean over all runs × episodes (rliable's ``aggregate_iqm``)."""
    _, metrics = _rliable()
    return float(metrics.aggregate_iqm(as_matrix(scores)))


def interval(scores, func, *, reps: int = 2000, confidence: float = 0.95,
             seed: int = 0) -> tuple[float, float, float]:
    """``(point, low, high)`` of ``func(matrix) -> float`` with a percentile stratified
    bootstrap over runs (``reps`` resamples, ``seed`` of the resampling)."""
    library, _ = _rliable()
    x = as_matrix(scores)
    point = float(func(x))
    if x.shape[0] == 1:
        return point, point, point
    with _seeded(seed) as rs:
        _, cis = library.get_interval_estimates(
            {"x": x}, lambda m: np.array([func(m)]), reps=int(reps),
            confidence_interval_size=confidence, random_state=rs)
    lo, hi = (float(v) for v in np.asarray(cis["x"]).reshape(2))
    return point, lo, hi


def iqm_interval(scores, **kw) -> tuple[float, float, float]:
    _, metrics = _rliable()
    return interval(scores, lambda m: float(metrics.aggregate_iqm(m)), **kw)


def probability_of_improvement(cost_x, cost_y, *, reps: int = 2000, confidence: float = 0.95,
                               seed: int = 0) -> tuple[float, float, float]:
    """``(P, low, high)``: the probability that X has a lower cost than Y on an episode
    (ties count one half), averaged over episodes, and its bootstrap interval."""
    library, _ = _rliable()
    x, y = as_matrix(cost_x, "cost_x"), as_matrix(cost_y, "cost_y")
    _same_episodes(x, y, "probability_of_improvement")

    def poi(a, b):
        return _poi(a, b)

    point = poi(x, y)
    if x.shape[0] == 1 and y.shape[0] == 1:
        return point, point, point
    with _seeded(seed) as rs:
        _, cis = library.get_interval_estimates(
            {"xy": (x, y)}, lambda a, b: np.array([poi(a, b)]), reps=int(reps),
            confidence_interval_size=confidence, random_state=rs)
    lo, hi = (float(v) for v in np.asarray(cis["xy"]).reshape(2))
    return point, lo, hi


def _poi(cost_x: np.ndarray, cost_y: np.ndarray) -> float:
    """rliable's ``metrics.probability_of_improvement`` on the scores −cost (the Mann–Whitney
    U statistic over all run pairs, per episode, / (n_x n_y), averaged over episodes),
    vectorised: rliable loops over episodes with scipy, 100× slower inside a bootstrap.
    ``tests/test_campaign.py`` checks that the two agree."""
    less = (cost_x[:, None, :] < cost_y[None, :, :]).mean(axis=(0, 1))
    ties = (cost_x[:, None, :] == cost_y[None, :, :]).mean(axis=(0, 1))
    return float(np.mean(less + 0.5 * ties))


def gap_closed(cost, expert, oracle) -> float:
    """``(IQM(expert) − IQM(cost)) / (IQM(expert) − IQM(oracle))``: 0 at the expert, 1 at
    the oracle."""
    e, o = iqm(expert), iqm(oracle)
    if not e > o:
        raise StatsError(f"the expert's IQM ({e:.4g}) is not above the oracle's ({o:.4g}): "
                         f"there is no gap to close on these episodes.")
    return (e - iqm(cost)) / (e - o)


def gap_closed_interval(cost, expert, oracle, **kw) -> tuple[float, float, float]:
    """:func:`gap_closed` and its interval (``expert``, ``oracle``: one row each, fixed)."""
    e, o = iqm(expert), iqm(oracle)
    if as_matrix(expert).shape[0] != 1 or as_matrix(oracle).shape[0] != 1:
        raise StatsError("gap_closed_interval takes deterministic (one-row) expert and oracle "
                         "scores.")
    gap_closed(cost, expert, oracle)  # the check
    _, metrics = _rliable()
    return interval(cost, lambda m: (e - float(metrics.aggregate_iqm(m))) / (e - o), **kw)


def geometric_mean_ratio(cost, reference) -> float:
    """exp(mean(log(cost[r, i] / reference[i]))) over runs × episodes; ``reference`` is one
    row (a deterministic policy on the same episodes)."""
    x, ref = as_matrix(cost), as_matrix(reference, "reference")
    _same_episodes(x, ref, "geometric_mean_ratio")
    if ref.shape[0] != 1:
        raise StatsError(f"the reference must be one row (deterministic), got {ref.shape[0]}.")
    if np.any(x <= 0) or np.any(ref <= 0):
        raise StatsError("geometric_mean_ratio needs costs > 0.")
    return float(np.exp(np.mean(np.log(x / ref))))


def geometric_mean_ratio_interval(cost, reference, **kw) -> tuple[float, float, float]:
    ref = as_matrix(reference, "reference")
    return interval(cost, lambda m: geometric_mean_ratio(m, ref), **kw)


def ratio_of_iqms_interval(cost, reference, **kw) -> tuple[float, float, float]:
    """IQM(cost) / IQM(reference) (``reference`` fixed: one row) and its interval."""
    r = iqm(reference)
    if not r > 0:
        raise StatsError(f"the reference IQM must be > 0, got {r}.")
    _, metrics = _rliable()
    return interval(cost, lambda m: float(metrics.aggregate_iqm(m)) / r, **kw)


def performance_profile(costs: dict, taus) -> dict[str, np.ndarray]:
    """Fraction of runs × episodes of each policy with a cost ≤ τ, for each τ."""
    taus = np.asarray(taus, float)
    out = {}
    for name, c in costs.items():
        x = as_matrix(c, name).ravel()
        out[name] = np.array([np.mean(x <= t) for t in taus])
    return out


__all__ = ["StatsError", "as_matrix", "gap_closed", "gap_closed_interval",
           "geometric_mean_ratio", "geometric_mean_ratio_interval", "interval", "iqm",
           "iqm_interval", "performance_profile", "probability_of_improvement",
           "ratio_of_iqms_interval"]
