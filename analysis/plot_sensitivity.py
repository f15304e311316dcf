"""Figure: task success rate vs normalised estimation error per property, with Wilson confidence
intervals, the fitted uni-modal curve and a dashed line at the threshold (paper, Fig. "Uni-modal
functions fitted"). Reads a sensitivity JSON written by drake_pns.sensitivity.save_sensitivity.

    python analysis/plot_sensitivity.py sensitivity.json --out sensitivity.png
    python analysis/plot_sensitivity.py demo.json --write-synthetic --out demo.png  # no simulation
"""

import argparse
import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from drake_pns import sensitivity as sens  # noqa: E402


def write_synthetic(path, seed=0):
    """A sensitivity file from known Gaussian curves with binomial noise (two properties)."""
    rng = np.random.default_rng(seed)
    levels = np.linspace(0.0, 1.5, 16)
    curves = {"dynamic_friction": (0.95, 0.0, 0.25), "static_friction": (0.9, 0.05, 1.2)}
    data = [
        sens.synthetic_data(name, levels, sens.UnimodalFit("gaussian", params), 100, rng)
        for name, params in curves.items()
    ]
    sens.save_sensitivity(path, sens.sensitivity_thresholds(data, meta={"source": "synthetic"}))


def plot(result, out, confidence=0.95):
    n = len(result.properties)
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3.2 * rows), sharey=True, squeeze=False)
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
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("path", help="sensitivity JSON (drake_pns.sensitivity.save_sensitivity)")
    ap.add_argument("--out", default="sensitivity.png", help="PNG to write")
    ap.add_argument("--confidence", type=float, default=0.95, help="Wilson interval confidence level")
    ap.add_argument("--write-synthetic", action="store_true", help="first write a synthetic file to PATH")
    args = ap.parse_args(argv)
    if args.write_synthetic:
        write_synthetic(args.path)
    plot(sens.load_sensitivity(args.path), args.out, args.confidence)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
