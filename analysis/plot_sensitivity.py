"""Figure: task success rate vs normalised estimation error per property, with Wilson confidence
intervals, the fitted uni-modal curve and a dashed line at the threshold (paper, Fig. "Uni-modal
functions fitted"). Reads sensitivity JSONs written by drake_pns.sensitivity.save_sensitivity,
each given as the file or as its folder (e.g. models/checkpoints/cartpole).

One input: one panel per property (drake_pns.plotting.plot_sensitivity). Several inputs (or
--overlay): one panel per input (task) with every property's data and fit overlaid and its
threshold dashed, as in the paper's main sensitivity figure. --families: a row per input and a
column per uni-modal family (Gaussian, Beta, Gamma), each family fitted afresh to every
property's data with its own threshold dashed, as in the paper's appendix figure ("Different
uni-modal functions fitted"); the family the file chose is marked with a star.

    python analysis/plot_sensitivity.py sensitivity.json --out sensitivity.png
    python analysis/plot_sensitivity.py runs/striking/sensitivity runs/edge_pushing/sensitivity \\
        models/checkpoints/cartpole --out sensitivity_tasks.png
    python analysis/plot_sensitivity.py models/checkpoints/striking models/checkpoints/edge_pushing \
        models/checkpoints/cartpole --families --out docs/figures/sensitivity_fits.png
    python analysis/plot_sensitivity.py demo.json --write-synthetic --out demo.png  # no simulation
"""

import argparse
import sys
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from drake_pns import sensitivity as sens  # noqa: E402
from drake_pns.plotting import plot_sensitivity  # noqa: E402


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


def sensitivity_file(path):
    """`path` itself, or `path`/sensitivity.json for a folder."""
    path = Path(path)
    return path / "sensitivity.json" if path.is_dir() else path


def label_of(result, path):
    return str(result.meta.get("task") or Path(path).resolve().parent.name)


def plot(result, out, confidence=0.95):
    plot_sensitivity(result, out, confidence)


def plot_overlay(results, out):
    """results: {label: SensitivityResult}; one panel per label, properties overlaid."""
    fig = Figure(figsize=(4.6 * len(results), 3.6))
    axes = fig.subplots(1, len(results), sharey=True, squeeze=False)[0]
    colours = matplotlib.colormaps["tab10"]
    for ax, (label, result) in zip(axes, results.items()):
        for j, ps in enumerate(result.properties):
            c = colours(j % 10)
            ax.plot(ps.data.levels, ps.data.success_rate, "o", ms=3, color=c, alpha=0.7)
            eps = np.linspace(0.0, ps.data.levels.max(), 200)
            tag = "sat." if ps.saturated else f"{ps.threshold:.2f}"
            ax.plot(eps, ps.fit(eps), color=c, label=f"{ps.name} ({ps.fit.family}, eps* {tag})")
            if not ps.saturated:
                ax.axvline(ps.threshold, ls="--", color=c, lw=1)
        ax.set_title(f"{label} (p = {result.p:g})")
        ax.set_xlabel("normalised estimation error")
        ax.set_ylim(-0.05, 1.05)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="lower left")
    axes[0].set_ylabel("task success rate")
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    return out


def family_fits(result):
    """{family: [(PropertySensitivity, UnimodalFit or None, threshold or None)]}: each family
    fitted to each property's data by the analysis' own rule (sens.sensitivity_thresholds with
    that family alone, at the file's p and eps_max): None where it does not converge, and no
    threshold where that rule finds the property saturated (no significant decline, or a
    crossing beyond the measured errors)."""
    out = {}
    for family in sens.FAMILIES:
        rows = []
        for ps in result.properties:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # the saturation notes of the analysis itself
                    (fitted,) = sens.sensitivity_thresholds(
                        [ps.data], p=result.p, families=(family,), eps_max=result.eps_max
                    ).properties
            except RuntimeError:  # the family does not converge on this data
                rows.append((ps, None, None))
                continue
            rows.append((ps, fitted.fit, None if fitted.saturated else fitted.threshold))
        out[family] = rows
    return out


def plot_families(results, out):
    """results: {label: SensitivityResult}; a row per label, a column per family."""
    families = sens.FAMILIES
    fig = Figure(figsize=(4.4 * len(families), 3.3 * len(results)))
    axes = fig.subplots(len(results), len(families), sharey=True, squeeze=False)
    colours = matplotlib.colormaps["tab10"]
    for row, (label, result) in zip(axes, results.items()):
        fits = family_fits(result)
        for ax, family in zip(row, families):
            for j, (ps, fit, th) in enumerate(fits[family]):
                c = colours(j % 10)
                ax.plot(ps.data.levels, ps.data.success_rate, "o", ms=3, color=c, alpha=0.7)
                if fit is None:
                    ax.plot([], [], color=c, label=f"{ps.name}: no fit")
                    continue
                eps = np.linspace(0.0, ps.data.levels.max(), 200)
                star = "*" if ps.fit.family == family else ""
                tag = "sat." if th is None else f"eps* {th:.2f}"
                ax.plot(eps, fit(eps), color=c, label=f"{ps.name}{star} ({tag}, RMSE {fit.rmse:.3f})")
                if th is not None:
                    ax.axvline(th, ls="--", color=c, lw=1)
            ax.set_title(f"{label}: {family}")
            ax.set_ylim(-0.05, 1.05)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=6, loc="lower left")
        row[0].set_ylabel("task success rate")
    for ax in axes[-1]:
        ax.set_xlabel("normalised estimation error")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("paths", nargs="+", help="sensitivity JSONs or folders holding sensitivity.json")
    ap.add_argument("--out", default="sensitivity.png", help="PNG to write")
    ap.add_argument("--confidence", type=float, default=0.95, help="Wilson interval confidence level")
    ap.add_argument("--overlay", action="store_true", help="overlay the properties even for one input")
    ap.add_argument("--write-synthetic", action="store_true", help="first write a synthetic file to PATH")
    ap.add_argument(
        "--families", action="store_true", help="a row per input, a column per family (the appendix figure)"
    )
    args = ap.parse_args(argv)
    if args.write_synthetic:
        if len(args.paths) != 1:
            ap.error("--write-synthetic takes one PATH")
        write_synthetic(args.paths[0])
    files = [sensitivity_file(p) for p in args.paths]
    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        print(f"plot_sensitivity: error: no sensitivity file {', '.join(missing)}", file=sys.stderr)
        return 2
    results = [sens.load_sensitivity(f) for f in files]
    labels = [label_of(r, f) for r, f in zip(results, files)]
    labels = [lab if labels.count(lab) == 1 else f"{lab} ({f.parent.name})" for lab, f in zip(labels, files)]
    if args.families:
        plot_families(dict(zip(labels, results)), args.out)
    elif len(results) == 1 and not args.overlay:
        plot(results[0], args.out, args.confidence)
    else:
        plot_overlay(dict(zip(labels, results)), args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
