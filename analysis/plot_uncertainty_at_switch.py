"""Figure: per property, the estimator's uncertainty at the switch (mixture std, normalised
units) of successful vs failed one-shot trials, with the switch threshold as a dashed line
(paper, "Uncertainty-Based Policy Switching": the threshold is a percentile of the uncertainty
over successful trials). Histograms of both groups plus a jittered strip of every trial.

Reads the uncertainty-threshold stage's ``uncertainty_data.json`` (or a ``pns evaluate
--records`` file) and, for the threshold lines, ``uncertainty_thresholds.json`` (default: the
one next to the data file; drake_pns.uncertainty.load_thresholds).

    python analysis/plot_uncertainty_at_switch.py runs/striking/uncertainty_thresholds/uncertainty_data.json \\
        --out uncertainty_at_switch.png
"""

import argparse
import math
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
from _artefacts import load_records  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from drake_pns.uncertainty import load_thresholds  # noqa: E402


def plot_uncertainty_at_switch(names, records, out, thresholds=None, q=None, bins=20, seed=0):
    """records: EpisodeRecord dicts; thresholds: (P,) normalised std or None. Writes `out`."""
    u = np.array([r["uncertainty_normalised"] for r in records], dtype=float).reshape(
        len(records), len(names)
    )
    ok = np.array([bool(r["success"]) for r in records])
    rng = np.random.default_rng(seed)  # jitter of the strip only
    cols = min(len(names), 3)
    rows = math.ceil(len(names) / cols)
    fig = Figure(figsize=(4.2 * cols, 3.3 * rows))
    axes = fig.subplots(rows, cols, squeeze=False)
    for j, (ax, name) in enumerate(zip(axes.flat, names)):
        finite = np.isfinite(u[:, j])
        lo, hi = (float(u[finite, j].min()), float(u[finite, j].max())) if finite.any() else (0.0, 1.0)
        has_line = thresholds is not None and np.isfinite(thresholds[j])  # inf: the switch ignores it
        if has_line:
            lo, hi = min(lo, thresholds[j]), max(hi, thresholds[j])
        edges = np.linspace(lo, hi if hi > lo else lo + 1e-3, bins + 1)
        top = 1
        for mask, colour, what in ((ok, "tab:green", "success"), (~ok, "tab:red", "failure")):
            vals = u[mask & finite, j]
            if vals.size:
                counts, _, _ = ax.hist(
                    vals,
                    edges,
                    histtype="stepfilled",
                    alpha=0.35,
                    color=colour,
                    label=f"{what} (n = {vals.size})",
                )
                top = max(top, counts.max())
        for mask, colour, y in ((ok, "tab:green", -0.08), (~ok, "tab:red", -0.18)):
            vals = u[mask & finite, j]
            ax.plot(vals, (y + rng.uniform(-0.03, 0.03, vals.size)) * top, "|", color=colour, ms=6, alpha=0.6)
        if has_line:
            below = float(np.mean(u[ok, j] <= thresholds[j])) if ok.any() else math.nan
            tag = f"threshold {thresholds[j]:.3g}" + (f" (q = {q:g} %)" if q is not None else "")
            ax.axvline(thresholds[j], ls="--", color="k", label=f"{tag}\n{below:.0%} of successes below")
        ax.set_ylim(-0.25 * top, 1.1 * top)
        ax.set_title(name if thresholds is None or has_line else f"{name} (no threshold: task-insensitive)")
        ax.set_xlabel("uncertainty at switch [normalised std]")
        ax.set_ylabel("trials")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(names) :]:
        ax.set_visible(False)
    fig.suptitle(f"uncertainty at the switch: {int(ok.sum())} successful, {int((~ok).sum())} failed trials")
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data", help="uncertainty_data.json, or a pns evaluate --records file")
    ap.add_argument("--thresholds", help="uncertainty_thresholds.json (default: next to DATA, if there)")
    ap.add_argument("--task", help="task, for a records file whose summary names none")
    ap.add_argument("--bins", type=int, default=20)
    ap.add_argument("--out", default="uncertainty_at_switch.png", help="PNG to write")
    args = ap.parse_args(argv)
    task, names, records = load_records(args.data, args.task)
    if not records:
        print(f"plot_uncertainty_at_switch: error: {args.data} holds no records", file=sys.stderr)
        return 2
    th_path = (
        Path(args.thresholds) if args.thresholds else Path(args.data).with_name("uncertainty_thresholds.json")
    )
    thresholds = q = None
    if th_path.is_file():
        th = load_thresholds(th_path, names=names)
        thresholds, q = th.thresholds, th.q
    elif args.thresholds:
        print(f"plot_uncertainty_at_switch: error: {th_path}: no such file", file=sys.stderr)
        return 2
    plot_uncertainty_at_switch(names, records, args.out, thresholds, q, args.bins)
    print(
        f"wrote {args.out} ({task}, {len(records)} trials"
        + (f", thresholds from {th_path})" if thresholds is not None else ", no thresholds)")
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
