"""Task sensitivity to estimation error (paper, "Task-Informed Exploration Reward Design" and
appendix "Sensitivity analysis"): success-rate data per property, uni-modal fits g(eps), the
error thresholds eps* with g(eps*) = p * max g, and their JSON file. numpy/scipy only.

Units: every error ``eps`` is an absolute estimation error in the property's NORMALISED space
(``PropertySet.normalize``, range [-1, 1]), so 0 <= eps <= ERROR_SPAN = 2.

Choices where the paper is silent (docs/DESIGN.md, "Learning"):

- p = 0.9 (DEFAULT_P): the paper says "a proportion p of the maximum" and gives no number.
- Each family is its distribution's pdf shape (scipy's shape/loc/scale convention) scaled so
  that its maximum over eps >= 0 is ``a`` (the peak success rate, in [0, 1]). Bounds keep each
  curve uni-modal: shape parameters >= 1, and loc <= 0 so that eps = 0 (the unperturbed policy,
  always measured) lies inside the support; without loc, gamma and beta with shape > 1 force
  g(0) = 0, which the optimiser cannot leave once there.

  * gaussian (a, mu, sigma): a * exp(-(eps - mu)^2 / (2 sigma^2)), mu in [0, max level].
  * gamma (a, shape k >= 1, loc <= 0, scale theta): shape z^(k-1) exp(-z), z = (eps - loc) /
    theta; mode loc + (k-1) theta. k = 1, loc = 0 is the exponential a * exp(-eps / theta).
  * beta (a, alpha >= 1, beta >= 1, loc <= 0) on x = (eps - loc) / (upper - loc), upper =
    eps_max = ERROR_SPAN by default: shape x^(alpha-1) (1-x)^(beta-1), zero at eps = upper.
    alpha = 1, loc = 0 is a * (1 - eps / upper)^(beta-1).

  A mode below 0 means g decreases on all of eps >= 0; the peak is then at eps = 0.
- A property counts as relevant only if its data show a decline: a one-sided two-proportion
  z-test of the success rate over the two smallest error levels against the two largest
  (``decline_p_value``) must reject "no decline" at DEFAULT_ALPHA = 0.05. Otherwise its curve is
  flat within the sampling noise, the fit's crossing (if any) is a fit to noise, and the
  property is marked saturated with threshold eps_max (measured on Striking: static friction,
  which Drake's discrete solvers ignore, got a "threshold" of 0.50 from a flat curve,
  33/60 ... 25/60, z = 1.5).
- Fits are weighted by trials (sigma = 1 / sqrt(n) in curve_fit); the reported RMSE is the
  trial-weighted RMSE, and select_best_fit picks the family with the lowest one.
"""

import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize, special, stats

from drake_pns.io import check_names, read_schema_json, write_json_atomic

SCHEMA = "drake_pns.sensitivity"
SCHEMA_VERSION = 1
DEFAULT_P = 0.9  # our choice; the paper gives no number
DEFAULT_ALPHA = 0.05  # significance level of the decline test (our choice)
ERROR_SPAN = 2.0  # largest absolute error in the normalised [-1, 1] space
FAMILIES = ("gaussian", "beta", "gamma")
PARAM_NAMES = {
    "gaussian": ("a", "mu", "sigma"),
    "gamma": ("a", "shape", "loc", "scale"),
    "beta": ("a", "alpha", "beta", "loc"),
}
_MIN_WIDTH = 1e-4  # [normalised units]; keeps widths away from 0 where the shapes are singular
_MAX_SHAPE = 1e3  # upper bound on gamma k and beta alpha, beta: far sharper than any data


# -- data --------------------------------------------------------------------------------------
@dataclass
class SensitivityData:
    """Task outcomes of the privileged policy with one property perturbed by ``levels``.

    levels: (L,) absolute errors, normalised units, >= 0; successes, trials: (L,) counts.
    """

    name: str
    levels: np.ndarray
    successes: np.ndarray
    trials: np.ndarray

    def __post_init__(self):
        self.levels = np.asarray(self.levels, dtype=float)
        self.successes = np.asarray(self.successes, dtype=int)
        self.trials = np.asarray(self.trials, dtype=int)
        shapes = {self.levels.shape, self.successes.shape, self.trials.shape}
        if len(shapes) != 1 or self.levels.ndim != 1 or self.levels.size == 0:
            raise ValueError(f"{self.name}: levels, successes, trials must be equal-length 1-D, got {shapes}")
        if not np.all(np.isfinite(self.levels)) or np.any(self.levels < 0):
            raise ValueError(f"{self.name}: error levels must be finite and >= 0, got {self.levels}")
        if np.any(self.trials < 1) or np.any(self.successes < 0) or np.any(self.successes > self.trials):
            raise ValueError(f"{self.name}: need 0 <= successes <= trials and trials >= 1 at every level")

    @property
    def success_rate(self):
        """(L,) successes / trials."""
        return self.successes / self.trials

    def interval(self, confidence=0.95):
        """Wilson score interval per level: (low, high), each (L,), for the given confidence."""
        return wilson_interval(self.successes, self.trials, confidence)

    def to_dict(self):
        return {
            "name": self.name,
            "levels": self.levels.tolist(),
            "successes": self.successes.tolist(),
            "trials": self.trials.tolist(),
        }


def wilson_interval(successes, trials, confidence=0.95):
    """Wilson score interval for binomial proportions (Wilson 1927); arrays broadcast."""
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    k, n = np.asarray(successes, dtype=float), np.asarray(trials, dtype=float)
    z = stats.norm.ppf(0.5 + 0.5 * confidence)
    rate, z2n = k / n, z * z / n
    centre = (rate + 0.5 * z2n) / (1.0 + z2n)
    half = z / (1.0 + z2n) * np.sqrt(rate * (1.0 - rate) / n + z2n / (4.0 * n))
    # clip: at k = 0 or k = n the bounds are exactly 0 or 1 up to round-off
    return np.clip(centre - half, 0.0, 1.0), np.clip(centre + half, 0.0, 1.0)


def synthetic_data(name, levels, curve, trials, rng):
    """Binomial draws of ``trials`` per level from success probability ``curve(levels)``."""
    levels = np.asarray(levels, dtype=float)
    n = np.broadcast_to(np.asarray(trials, dtype=int), levels.shape)
    prob = np.clip(curve(levels), 0.0, 1.0)
    return SensitivityData(name, levels, rng.binomial(n, prob), n)


# -- uni-modal families ------------------------------------------------------------------------
def _gaussian_log(eps, mu, sigma):
    return -0.5 * ((eps - mu) / sigma) ** 2


def _gamma_log(eps, k, loc, theta):
    """log of the gamma pdf shape, up to a constant; 0 density below loc."""
    z = np.maximum(eps - loc, 0.0) / theta
    # xlogy(0, 0) = 0 keeps k = 1 (exponential decay) finite at z = 0
    return np.where(eps >= loc, special.xlogy(k - 1.0, z) - z, -np.inf)


def _beta_log(eps, alpha, beta, loc, upper):
    """log of the beta pdf shape on [loc, upper], up to a constant; 0 density outside."""
    x = (eps - loc) / (upper - loc)
    xc = np.clip(x, 0.0, 1.0)
    inside = (x >= 0.0) & (x <= 1.0)
    return np.where(inside, special.xlogy(alpha - 1.0, xc) + special.xlog1py(beta - 1.0, -xc), -np.inf)


def _mode(family, params, upper):
    """Mode of the un-truncated shape [normalised units] (may be < 0: then g decreases on eps >= 0)."""
    if family == "gaussian":
        return params[1]
    if family == "gamma":
        _, k, loc, theta = params
        return loc + (k - 1.0) * theta
    _, alpha, beta, loc = params
    if alpha + beta <= 2.0:  # alpha = beta = 1: flat; any point is a mode
        return loc
    return loc + (alpha - 1.0) / (alpha + beta - 2.0) * (upper - loc)


@dataclass(frozen=True)
class UnimodalFit:
    """A fitted g(eps): success rate vs normalised error, for eps >= 0. ``params`` in
    PARAM_NAMES order; ``g`` is scaled so that its maximum over eps >= 0 is ``a``."""

    family: str
    params: tuple
    rmse: float = float("nan")  # trial-weighted RMSE on the fitted data [success rate]
    upper: float = ERROR_SPAN  # beta only: end of support, g(upper) = 0 [normalised units]

    def _log_shape(self, eps):
        if self.family == "gaussian":
            return _gaussian_log(eps, *self.params[1:])
        if self.family == "gamma":
            return _gamma_log(eps, *self.params[1:])
        return _beta_log(eps, *self.params[1:], self.upper)

    def __call__(self, eps):
        eps = np.asarray(eps, dtype=float)
        eps_peak = max(_mode(self.family, self.params, self.upper), 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            log_g = self._log_shape(eps) - self._log_shape(np.float64(eps_peak))
        return self.params[0] * np.exp(log_g)

    def peak(self):
        """(eps at the maximum over eps >= 0, maximum success rate = a)."""
        return max(float(_mode(self.family, self.params, self.upper)), 0.0), float(self.params[0])

    def to_dict(self):
        names = PARAM_NAMES[self.family]
        return {
            "family": self.family,
            "params": dict(zip(names, map(float, self.params))),
            "rmse": float(self.rmse),
            "upper": float(self.upper),
        }

    @classmethod
    def from_dict(cls, d):
        _check_family(d["family"])
        params = tuple(float(d["params"][n]) for n in PARAM_NAMES[d["family"]])
        return cls(d["family"], params, float(d["rmse"]), float(d["upper"]))


def _check_family(family):
    if family not in FAMILIES:
        raise ValueError(f"unknown uni-modal family {family!r}; known: {', '.join(FAMILIES)}")


def _weighted_rmse(residual, weights):
    return float(np.sqrt(np.sum(weights * residual**2) / np.sum(weights)))


def _bounds(family, top):
    """Box bounds keeping every curve uni-modal (shape parameters >= 1, loc <= 0)."""
    if family == "gaussian":
        return [0.0, 0.0, _MIN_WIDTH], [1.0, top, 100.0 * top]
    if family == "gamma":
        return [0.0, 1.0, -ERROR_SPAN, _MIN_WIDTH], [1.0, _MAX_SHAPE, 0.0, 100.0 * top]
    return [0.0, 1.0, 1.0, -ERROR_SPAN], [1.0, _MAX_SHAPE, _MAX_SHAPE, 0.0]


def _starts(family, levels, rates):
    """Initial guesses: peak height from the data and a small grid over the shape (multi-start)."""
    a0 = float(np.clip(rates.max(), 1e-3, 1.0))
    span = max(float(levels.max()), 1e-2)
    if family == "gaussian":
        mu0 = float(levels[np.argmax(rates)])
        return [(a0, mu, w * span) for mu in {0.0, mu0} for w in (0.1, 0.3, 1.0, 3.0)]
    loc = -0.25 * span  # a 2 x 2 grid: on our test curves a 3 x 3 x 2 grid found no better optimum
    if family == "gamma":
        return [(a0, k, loc, w * span) for k in (1.0, 4.0) for w in (0.1, 0.5)]
    return [(a0, al, be, loc) for al in (1.0, 4.0) for be in (2.0, 10.0)]


def fit_unimodal(levels, rates, family, trials=None, upper=ERROR_SPAN):
    """Fit one family to success ``rates`` (L,) at normalised error ``levels`` (L,), >= 0.

    ``trials`` (L,) weights each level (curve_fit sigma = 1 / sqrt(n)); ``upper`` is the beta
    family's end of support [normalised units]. Returns the best fit over several starts.
    """
    _check_family(family)
    levels, rates = np.asarray(levels, dtype=float), np.asarray(rates, dtype=float)
    weights = np.ones_like(levels) if trials is None else np.asarray(trials, dtype=float)
    if levels.shape != rates.shape or levels.shape != weights.shape or levels.size < len(PARAM_NAMES[family]):
        raise ValueError(
            f"need equal-length levels, rates, trials, at least as many as {family}'s "
            f"parameters; got {levels.shape}, {rates.shape}, {weights.shape}"
        )
    if family == "beta" and levels.max() > upper:
        raise ValueError(f"beta fit: levels reach {levels.max():g}, beyond its support end {upper:g}")
    lower, upper_b = _bounds(family, max(float(levels.max()), 1e-2))

    def model(eps, *p):
        return UnimodalFit(family, p, upper=upper)(eps)

    best = None
    for p0 in _starts(family, levels, rates):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", optimize.OptimizeWarning)
                p, _ = optimize.curve_fit(
                    model,
                    levels,
                    rates,
                    p0=np.clip(p0, lower, upper_b),
                    sigma=1.0 / np.sqrt(weights),
                    bounds=(lower, upper_b),
                    maxfev=5000,
                )
        except (RuntimeError, ValueError):
            continue
        rmse = _weighted_rmse(model(levels, *p) - rates, weights)
        if best is None or rmse < best.rmse:
            best = UnimodalFit(family, tuple(float(v) for v in p), rmse, float(upper))
    if best is None:
        raise RuntimeError(f"{family} fit did not converge from any start")
    return best


def select_best_fit(levels, rates, trials=None, families=FAMILIES, upper=ERROR_SPAN):
    """The family with the lowest trial-weighted RMSE (families that fail to fit are skipped)."""
    fits = []
    for family in families:
        try:
            fits.append(fit_unimodal(levels, rates, family, trials, upper))
        except (RuntimeError, ValueError) as err:
            warnings.warn(f"{family} fit skipped: {err}", stacklevel=2)
    if not fits:
        raise RuntimeError(f"no family in {tuple(families)} could be fitted")
    return min(fits, key=lambda f: f.rmse)


# -- thresholds --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Threshold:
    """eps* [normalised units]; ``saturated``: g never fell below p * max g up to eps_max, so
    eps* = eps_max (the property hardly matters to the task within the range)."""

    value: float
    saturated: bool


def threshold(fit, p=DEFAULT_P, eps_max=ERROR_SPAN):
    """Largest eps* >= argmax g with g >= p * max g on [argmax, eps*] (brentq beyond the peak).

    The families are uni-modal by construction, so g decreases beyond the peak and the first
    crossing is the answer. Raises ValueError for p outside (0, 1) or a zero curve; returns
    Threshold(eps_max, saturated=True) if g stays above p * max g up to eps_max, or if its peak
    lies beyond eps_max (success rising with the error over the whole range measured: the
    property's error does not hurt there).
    """
    if not 0.0 < p < 1.0:
        raise ValueError(f"p must be in (0, 1), got {p}")
    eps_peak, g_peak = fit.peak()
    if g_peak <= 0.0:
        raise ValueError(f"{fit.family} fit has zero peak success rate: no threshold exists")
    if eps_peak >= eps_max:
        return Threshold(float(eps_max), True)
    level = p * g_peak
    if fit(eps_max) >= level:
        return Threshold(float(eps_max), True)
    root = optimize.brentq(lambda e: float(fit(e)) - level, eps_peak, eps_max, xtol=1e-10)
    return Threshold(float(root), False)


@dataclass(frozen=True)
class PropertySensitivity:
    """One property's data, chosen fit and threshold [normalised units]."""

    data: SensitivityData
    fit: UnimodalFit
    threshold: float
    saturated: bool
    decline_p: float = float("nan")
    """decline_p_value of the data (NaN in files written before the test existed)."""

    @property
    def name(self):
        return self.data.name


@dataclass(frozen=True)
class SensitivityResult:
    """Thresholds of all properties, in the order the datasets were given."""

    properties: tuple
    p: float = DEFAULT_P
    eps_max: float = ERROR_SPAN
    meta: dict = field(default_factory=dict)  # free-form provenance (task, policy, seed, ...)

    @property
    def names(self):
        return tuple(ps.name for ps in self.properties)

    @property
    def thresholds(self):
        """(P,) eps* per property [normalised units], for the exploration reward."""
        return np.array([ps.threshold for ps in self.properties])

    def __getitem__(self, name):
        for ps in self.properties:
            if ps.name == name:
                return ps
        raise KeyError(f"no property {name!r}; known: {', '.join(self.names)}")


def decline_p_value(data, k=2):
    """One-sided p-value of "success does not decline with the error": a two-proportion z-test
    of the pooled success rate over the k smallest error levels against the k largest
    (normal approximation, pooled variance). Small: the data show a decline."""
    order = np.argsort(data.levels)
    lo, hi = order[:k], order[-k:]
    s1, n1 = float(data.successes[lo].sum()), float(data.trials[lo].sum())
    s2, n2 = float(data.successes[hi].sum()), float(data.trials[hi].sum())
    pooled = (s1 + s2) / (n1 + n2)
    se = np.sqrt(pooled * (1.0 - pooled) * (1.0 / n1 + 1.0 / n2))
    if se == 0.0:  # all successes or all failures everywhere: no decline
        return 1.0
    return float(stats.norm.sf((s1 / n1 - s2 / n2) / se))


def sensitivity_thresholds(
    datasets, p=DEFAULT_P, families=FAMILIES, eps_max=ERROR_SPAN, meta=None, alpha=DEFAULT_ALPHA
):
    """Fit each property's data (best family by weighted RMSE) and compute its threshold; a
    property without a significant decline (decline_p_value >= alpha) is saturated at eps_max."""
    out = []
    for data in datasets:
        fit = select_best_fit(data.levels, data.success_rate, data.trials, families, upper=eps_max)
        th = threshold(fit, p, eps_max)
        p_decline = decline_p_value(data)
        value = th.value
        if p_decline >= alpha:
            saturated, value = True, float(eps_max)
            warnings.warn(
                f"{data.name}: no significant decline of success with the error (one-sided p = "
                f"{p_decline:.3f} >= {alpha:g}; the fit crossed p x max at {th.value:g}): saturated, "
                f"threshold eps_max = {eps_max:g}",
                stacklevel=2,
            )
        else:
            # A crossing beyond the largest measured error is an extrapolation of the fit: the
            # data never showed the decline there, so it counts as saturated too.
            saturated = th.saturated or th.value > float(np.max(data.levels))
            if saturated:
                warnings.warn(
                    f"{data.name}: success stays above {p:g} x max over the measured errors "
                    f"(threshold {th.value:g} beyond them or at eps_max = {eps_max:g}; saturated)",
                    stacklevel=2,
                )
        out.append(PropertySensitivity(data, fit, value, saturated, p_decline))
    return SensitivityResult(tuple(out), float(p), float(eps_max), dict(meta or {}))


# -- files -------------------------------------------------------------------------------------
def save_sensitivity(path, result):
    """Write a SensitivityResult to JSON (atomic), with schema version and property names."""
    write_json_atomic(
        path,
        {
            "schema": SCHEMA,
            "schema_version": SCHEMA_VERSION,
            "property_names": list(result.names),
            "p": result.p,
            "eps_max": result.eps_max,
            "meta": result.meta,
            "properties": [
                {
                    **ps.data.to_dict(),
                    "fit": ps.fit.to_dict(),
                    "threshold": ps.threshold,
                    "saturated": ps.saturated,
                    "decline_p": ps.decline_p,
                }
                for ps in result.properties
            ],
        },
    )


def load_sensitivity(path, names=None):
    """Read a file from save_sensitivity; ``names`` (if given) must match the stored order."""
    d = read_schema_json(path, SCHEMA, SCHEMA_VERSION)
    check_names(path, d["property_names"], names, "sensitivity")
    props = tuple(
        PropertySensitivity(
            SensitivityData(e["name"], e["levels"], e["successes"], e["trials"]),
            UnimodalFit.from_dict(e["fit"]),
            float(e["threshold"]),
            bool(e["saturated"]),
            float(e.get("decline_p", float("nan"))),
        )
        for e in d["properties"]
    )
    return SensitivityResult(props, float(d["p"]), float(d["eps_max"]), d.get("meta", {}))
