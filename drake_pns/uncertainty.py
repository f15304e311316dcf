"""Uncertainty of the property estimator and the switch thresholds (paper, "Uncertainty-Based
Policy Switching"): the ensemble's mixture moments and the q-th percentile of the uncertainty
over successful trials, with their JSON file. numpy only. The torch twin of
``ensemble_moments`` is ``drake_pns.learning.estimator.mixture_moments``: it is the one that
training, evaluation and the deployed estimator run (this module may not import torch); both
implement the paper's formula and the tests check each on hand-computed cases.

Units: means and variances are in the NORMALISED property space ([-1, 1], PropertySet.normalize).
"Uncertainty" is whatever per-property quantity the caller thresholds (we use the mixture's
standard deviation, ``EnsembleMoments.std``); the thresholds file records the estimator identity
so that thresholds computed for one estimator are not applied to another.
"""

from dataclasses import dataclass

import numpy as np

from drake_pns.io import check_names, read_schema_json, write_json_atomic

SCHEMA = "drake_pns.uncertainty_thresholds"
SCHEMA_VERSION = 1
DEFAULT_Q = 90.0  # [%] our choice; the paper names a percentile without its value


@dataclass(frozen=True)
class EnsembleMoments:
    """Moments of the equally weighted Gaussian mixture, each (..., P), diagonal only."""

    mean: np.ndarray  # mixture mean: the property estimate
    variance: np.ndarray  # aleatoric + epistemic
    aleatoric: np.ndarray  # mean of the members' variances
    epistemic: np.ndarray  # variance of the members' means

    @property
    def std(self):
        """(..., P) mixture standard deviation: the uncertainty the switch thresholds."""
        return np.sqrt(self.variance)


def ensemble_moments(means, variances):
    """Mixture moments (Lakshminarayanan et al. 2017) of M members along axis 0.

    means, variances: (M, ..., P). The paper's diagonal formula is
    var = mean_i(var_i) + mean_i(mu_i^2) - mean^2; we evaluate its second part as
    mean_i((mu_i - mean)^2), equal in exact arithmetic and never negative in floating point.
    """
    means, variances = np.asarray(means, dtype=float), np.asarray(variances, dtype=float)
    if means.shape != variances.shape or means.ndim < 2:
        raise ValueError(
            f"means and variances must share a shape (M, ..., P); got {means.shape}, {variances.shape}"
        )
    if np.any(variances < 0):
        raise ValueError("member variances must be >= 0")
    mean = means.mean(axis=0)
    aleatoric = variances.mean(axis=0)
    epistemic = ((means - mean) ** 2).mean(axis=0)
    return EnsembleMoments(mean, aleatoric + epistemic, aleatoric, epistemic)


def percentile_thresholds(uncertainties, success, q=DEFAULT_Q):
    """(P,) per property, the q-th percentile [%] of the uncertainty at switch time over the
    successful trials: q% of successful trials had an uncertainty below it.

    uncertainties: (n_trials, P); success: (n_trials,) bool. numpy's linear interpolation.
    """
    u = np.asarray(uncertainties, dtype=float)
    ok = np.asarray(success)
    if u.ndim != 2 or ok.shape != (u.shape[0],):
        raise ValueError(
            f"need uncertainties (n_trials, P) and success (n_trials,); got {u.shape}, {ok.shape}"
        )
    if ok.dtype != bool:
        raise ValueError(f"success must be boolean, got dtype {ok.dtype}")
    if not 0.0 < q <= 100.0:
        raise ValueError(f"q must be in (0, 100], got {q}")
    if not ok.any():
        raise ValueError(f"no successful trials among {ok.size}: uncertainty thresholds are undefined")
    if not np.all(np.isfinite(u[ok])):
        raise ValueError("non-finite uncertainty in a successful trial")
    return np.percentile(u[ok], q, axis=0)


@dataclass(frozen=True)
class UncertaintyThresholds:
    """Switch thresholds per property, with what they were computed from."""

    names: tuple
    thresholds: np.ndarray  # (P,) same units as the uncertainty (normalised std)
    q: float  # percentile [%]
    estimator_id: str  # the caller's identity of the estimator (e.g. checkpoint hash)
    n_success: int = 0
    n_trials: int = 0

    def __post_init__(self):
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "thresholds", np.asarray(self.thresholds, dtype=float))
        if self.thresholds.shape != (len(self.names),):
            raise ValueError(f"{len(self.names)} names but thresholds of shape {self.thresholds.shape}")


def compute_thresholds(names, uncertainties, success, estimator_id, q=DEFAULT_Q, relevant=None):
    """percentile_thresholds wrapped with its provenance. relevant: (P,) bool, None = all; a
    property the task is insensitive to (False: saturated in the sensitivity stage) gets the
    threshold +inf, so the switch never waits for it (its uncertainty need not shrink: the task
    succeeds at any error in its range)."""
    th = percentile_thresholds(uncertainties, success, q)
    if relevant is not None:
        relevant = np.asarray(relevant, dtype=bool)
        if relevant.shape != th.shape:
            raise ValueError(f"relevant mask of shape {relevant.shape} for {th.shape[0]} properties")
        th = np.where(relevant, th, np.inf)
    ok = np.asarray(success)
    return UncertaintyThresholds(tuple(names), th, float(q), str(estimator_id), int(ok.sum()), int(ok.size))


def save_thresholds(path, th):
    """Write UncertaintyThresholds to JSON (atomic); an infinite threshold (a property the
    switch ignores) is written as null."""
    write_json_atomic(
        path,
        {
            "schema": SCHEMA,
            "schema_version": SCHEMA_VERSION,
            "property_names": list(th.names),
            "thresholds": [float(t) if np.isfinite(t) else None for t in th.thresholds],
            "q": th.q,
            "estimator_id": th.estimator_id,
            "n_success": th.n_success,
            "n_trials": th.n_trials,
        },
    )


def load_thresholds(path, names=None, estimator_id=None):
    """Read a thresholds file; ``names`` and ``estimator_id`` (if given) must match it."""
    d = read_schema_json(path, SCHEMA, SCHEMA_VERSION)
    check_names(path, d["property_names"], names, "uncertainty thresholds")
    if estimator_id is not None and d["estimator_id"] != estimator_id:
        raise ValueError(
            f"{path}: thresholds were computed for estimator {d['estimator_id']!r}, not {estimator_id!r}"
        )
    return UncertaintyThresholds(
        tuple(d["property_names"]),
        [np.inf if t is None else float(t) for t in d["thresholds"]],
        float(d["q"]),
        d["estimator_id"],
        int(d["n_success"]),
        int(d["n_trials"]),
    )
