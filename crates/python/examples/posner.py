"""A Posner sweep from Python: mean reaction time and miss rate by condition
and CTOA, as a table and (when matplotlib is installed) a figure.

    python crates/python/examples/posner.py --trials 50 --fast --out posner.png
"""

import argparse

import numpy as np

import aif_attention as aif


def sweep(trials, ctoas, seed, fast):
    """Runs every condition at every CTOA; returns {condition: (mean RT, miss rate) per CTOA}."""
    r = aif.run_trials(aif.CONDITIONS, ctoa=ctoas, n=trials, seed=seed, fast=fast)
    table = {}
    for c in aif.CONDITIONS:
        rows = [(r["condition"] == c) & (r["ctoa"] == k) for k in ctoas]
        table[c] = [(np.nanmean(r["rt"][m]), np.isnan(r["rt"][m]).mean()) for m in rows]
    return table


def plot(table, ctoas, path):
    """Writes the mean RT by CTOA, one line per condition; False without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    fig, ax = plt.subplots(figsize=(6, 4))
    for c, cells in table.items():
        ax.plot(ctoas, [rt for rt, _ in cells], marker="o", label=c)
    ax.set_xlabel("CTOA (steps)")
    ax.set_ylabel("mean reaction time (steps)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    return True


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=50, help="trials per condition and CTOA")
    p.add_argument("--ctoas", type=int, nargs="+", default=[0, 100, 200, 300, 400, 500, 600])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fast", action="store_true", help="the eighth-width VAE")
    p.add_argument("--out", default="posner.png", help="the figure (needs matplotlib)")
    args = p.parse_args(argv)
    table = sweep(args.trials, args.ctoas, args.seed, args.fast)
    print("CTOA " + "".join(f"{c:>25}" for c in aif.CONDITIONS))
    for i, k in enumerate(args.ctoas):
        cells = "".join(f"{table[c][i][0]:>13.1f} ({100 * table[c][i][1]:3.0f}% miss)" for c in aif.CONDITIONS)
        print(f"{k:>4} {cells}")
    if plot(table, args.ctoas, args.out):
        print(f"wrote {args.out}")
    else:
        print("matplotlib is not installed: no figure")


if __name__ == "__main__":
    main()
