"""Figures computed from the project's result files (matplotlib's object API: no pyplot, no
global backend change, so importing this module has no side effects)."""

import math

import numpy as np


def plot_sensitivity(result, out, confidence=0.95):
    """Success rate vs normalised estimation error per property (Wilson CIs), the fitted
    uni-modal curve and a dashed line at the threshold (paper, Fig. "Uni-modal functions")."""
    from matplotlib.figure import Figure

    n = len(result.properties)
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig = Figure(figsize=(4 * cols, 3.2 * rows))
    axes = fig.subplots(rows, cols, sharey=True, squeeze=False)
    for ax, ps in zip(axes.flat, result.properties):
        rate = ps.data.success_rate
        lo, hi = ps.data.interval(confidence)
        ax.errorbar(
            ps.data.levels,
            rate,
            yerr=np.maximum([rate - lo, hi - rate], 0.0),
            fmt="o",
            ms=4,
            capsize=2,
            color="tab:blue",
            label=f"data ({confidence:.0%} Wilson CI)",
        )
        eps = np.linspace(0.0, max(ps.data.levels.max(), ps.threshold), 300)
        ax.plot(eps, ps.fit(eps), color="tab:orange", label=f"{ps.fit.family} fit (RMSE {ps.fit.rmse:.3f})")
        tag = " (saturated)" if ps.saturated else ""
        ax.axvline(ps.threshold, ls="--", color="k", label=f"threshold {ps.threshold:.3f}{tag}")
        ax.set_title(ps.name)
        ax.set_xlabel("normalised estimation error")
        ax.set_ylim(-0.05, 1.05)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    for ax in axes[:, 0]:
        ax.set_ylabel("task success rate")
    fig.suptitle(f"task sensitivity, p = {result.p:g}")
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    return out


