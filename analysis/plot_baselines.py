"""Figure and table: the paper's main comparison on our physics, from a `pns baselines`
results.json. One bar per method measured (mean over seeds, 95 % Wilson interval as the error
bar, the seeds' spread as dots) beside the paper's number where it reports one (Striking), and a
markdown table of both, with exploration success where the method explores.

    python analysis/plot_baselines.py models/checkpoints/striking/results.json \\
        --out docs/figures/baselines_striking.png --table
"""

import argparse
import json
import sys

import matplotlib

matplotlib.use("Agg")
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from drake_pns.baselines import METHODS, NOT_BUILT, PAPER_STRIKING, check_results  # noqa: E402

ORDER = METHODS + NOT_BUILT


def rows(results):
    """(method, ours entry or None, paper entry or None) in table order, methods with neither
    left out."""
    paper = PAPER_STRIKING if results["task"] == "striking" else {}
    out = []
    for m in ORDER:
        ours, theirs = results["methods"].get(m), paper.get(m)
        if ours or theirs:
            out.append((m, ours, theirs))
    return out


def _pct(x):
    return "-" if x is None else f"{100 * x:.1f}"


def table(results):
    lines = [
        "| method | success (ours) [%] | 95 % CI | seeds | exploration success (ours) [%] | paper success [%] | paper exploration [%] |",
        "|---|---|---|---|---|---|---|",
    ]
    for m, ours, theirs in rows(results):
        if ours:
            lo, hi = ours["success_rate_ci95"]
            cells = [_pct(ours["success_rate"]), f"{100 * lo:.1f}-{100 * hi:.1f}", str(len(ours["seeds"]))]
            cells.append(_pct(ours.get("exploration_success_rate")))
        else:
            cells = ["not run", "-", "-", "-"]
        theirs = theirs or {}
        cells += [_pct(theirs.get("success_rate")), _pct(theirs.get("exploration_success_rate"))]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(results, out):
    data = rows(results)
    fig = Figure(figsize=(max(1.1 * len(data) + 2, 8.0), 4))
    ax = fig.subplots()
    for i, (_, ours, theirs) in enumerate(data):
        if ours:
            lo, hi = ours["success_rate_ci95"]
            r = ours["success_rate"]
            ax.bar(i - 0.2, r, 0.4, color="tab:blue", yerr=[[r - lo], [hi - r]], capsize=3)
            ax.plot([i - 0.2] * len(ours["success_rate_per_seed"]), ours["success_rate_per_seed"], "k.", ms=4)
        if theirs:
            ax.bar(i + 0.2, theirs["success_rate"], 0.4, color="tab:gray")
    handles = [Patch(color="tab:blue", label=f"ours (Drake, {results['episodes']} episodes, 95 % CI)")]
    if results["task"] == "striking":
        handles.append(Patch(color="tab:gray", label="paper (Isaac Gym, mean of 3 seeds)"))
    ax.set_xticks(range(len(data)), [m for m, _, _ in data], rotation=30, ha="right")
    ax.set_ylim(0, 1)
    ax.set_ylabel("one-shot success rate")
    ax.set_title(
        f"{results['task']}: budget {results['budget_env_steps']:,} env steps per method ({results.get('date', '')})"
    )
    ax.legend(handles=handles, loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=120)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results", help="a results.json written by pns baselines")
    ap.add_argument("--out", help="figure path (PNG)")
    ap.add_argument("--table", action="store_true", help="print the markdown table")
    args = ap.parse_args(argv)
    try:
        results = check_results(json.loads(open(args.results).read()))
    except (OSError, ValueError) as err:
        print(f"plot_baselines: error: {args.results}: {err}", file=sys.stderr)
        return 2
    if args.out:
        plot(results, args.out)
        print(f"wrote {args.out}")
    if args.table or not args.out:
        print(table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
