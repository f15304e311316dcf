"""Figure: task success rate vs normalised estimation error per property, with Wilson confidence
intervals, the fitted uni-modal curve and a dashed line at the threshold (paper, Fig. "Uni-modal
functions fitted"). Reads a sensitivity JSON written by drake_pns.sensitivity.save_sensitivity.

    python analysis/plot_sensitivity.py sensitivity.json --out sensitivity.png
    python analysis/plot_sensitivity.py demo.json --write-synthetic --out demo.png  # no simulation
"""

import argparse

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402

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


def plot(result, out, confidence=0.95):
    plot_sensitivity(result, out, confidence)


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
