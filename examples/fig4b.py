#!/usr/bin/env python3
"""The paper's Fig. 4B from a recording: a box plot of the displacement each motion
primitive produced (measured by the camera, cm), one box per primitive, with the
library's predicted displacement marked.

    python3 examples/fig4b.py recordings/run-... [--out fig4b.png]

Needs the ``brittlestar`` Python package with its ``plot`` extra (matplotlib):
``pip install './python[plot]'``. It imports the installed package, never the
checkout's copy.
"""

import argparse
import sys

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from brittlestar import read_run  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="run directories (or run.mcap files)")
    ap.add_argument("--out", default="fig4b.png")
    a = ap.parse_args()
    prims = [read_run(r).primitives for r in a.runs]
    import pandas as pd

    df = pd.concat([p for p in prims if len(p)], ignore_index=True)
    df = df[df["measured_norm_m"].notna()]
    if df.empty:
        sys.exit("no measured primitive in these runs")
    names = sorted(df["name"].unique())
    data = [df.loc[df["name"] == n, "measured_norm_m"].to_numpy() * 100 for n in names]
    pred = [df.loc[df["name"] == n, "predicted_norm_m"].mean() * 100 for n in names]
    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    ax.boxplot(data)
    ax.set_xticks(range(1, len(names) + 1), [f"{n}\n(n={len(d)})" for n, d in zip(names, data)])
    ax.scatter(range(1, len(names) + 1), pred, marker="x", color="tab:red", label="predicted", zorder=3)
    ax.set_ylabel("displacement per primitive (cm)")
    ax.set_title("Displacement by motion primitive (cf. Fig. 4B)")
    ax.legend(loc="upper right")
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(a.out)
    print(a.out)


if __name__ == "__main__":
    main()
