"""Figure: the restitution calibration of every scene (e realised vs Hunt-Crossley dissipation),
with the worst error over strike speeds, masses and impact phases as a band, and the range each
task samples. Reads models/calibration/restitution.json (written by `pns calibrate`).

    python analysis/plot_restitution_calibration.py --out restitution_calibration.png
"""

import argparse
import json

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from drake_pns.properties import property_set  # noqa: E402
from drake_pns.scene.restitution import CALIBRATION_FILE  # noqa: E402


def main(out):
    data = json.loads(CALIBRATION_FILE.read_text())
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, task in zip(axes, ("striking", "edge_pushing")):
        for fidelity, color in (("training", "tab:blue"), ("hifi", "tab:orange")):
            entry = data[f"{task}/{fidelity}"]
            d, e = np.array(entry["dissipations"]), np.array(entry["restitutions"])
            err = np.array(entry["meta"].get("max_abs_error_per_d", np.zeros_like(e)))[: len(d)]
            ax.plot(d, e, "o-", color=color, label=f"{fidelity} (h = {entry['meta']['time_step_s']:.4f} s)")
            ax.fill_between(d, np.clip(e - err, 0, None), e + err, color=color, alpha=0.2)
        pset = property_set(task)
        hi = pset.high[pset.index("restitution")]
        ax.axhspan(0, hi, color="green", alpha=0.1, label=f"sampled range [0, {hi:g}]")
        ax.set_xscale("symlog", linthresh=1.0)
        ax.set_xlabel("Hunt-Crossley dissipation d [s/m]")
        ax.set_title(task)
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("coefficient of restitution e [-]")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    print(f"wrote {out}")


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", default="restitution_calibration.png")
    main(p.parse_args().out)
