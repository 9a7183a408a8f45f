"""Fig. 14: planner iterations with and without gradient normalisation."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..sim.engine import simulate
from ..sim.metrics import compute_metrics
from .common import PAPER_FIG14_AT_LEAST_13, _config, _plt, _save, _say, _with_planner


def experiment_iterations(out: Path, quick=False):
    base = _config("paper_2uav.yaml").with_overrides(duration=300.0 if quick else 1000.0)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 4))
    result = {"duration_s": base.duration, "paper_at_least_13": PAPER_FIG14_AT_LEAST_13, "variants": {}}
    for name, options in (("normalised, L", {}), ("normalised", {"consistent_direction": False}),
                          ("not normalised, L", {"gradient_normalization": False}),
                          ("not normalised", {"gradient_normalization": False, "consistent_direction": False})):
        scenario = _with_planner(base, **options)
        metrics = compute_metrics(simulate(scenario), scenario)
        histogram = metrics["iterations"]["histogram"]
        result["variants"][name] = {"histogram": histogram, "mean": metrics["iterations"]["mean"],
                                    "at_least_13": int(sum(histogram[13:])),
                                    "share_5_to_9": float(sum(histogram[5:10]) / max(1, sum(histogram)))}
        ax.bar(np.arange(len(histogram)) + 0.2 * len(result["variants"]) - 0.4, histogram, width=0.2, label=name)
    ax.set(yscale="log", xlabel="iterations per planning step", ylabel="count",
           title="Fig. 14: planner iterations (L: consistent circular direction)")
    ax.legend()
    result["figures"] = [_save(fig, out, "fig14_iterations.png")]
    _say("iterations: done")
    return result


def report_iterations(r):
    lines = [f"## Fig. 14: planner iterations ({r['duration_s']:.0f} s)", "",
             "| variant | mean | share of steps with 5-9 iterations | steps with >= 13 iterations (paper) |", "|---|---|---|---|"]
    for name, row in r["variants"].items():
        paper = PAPER_FIG14_AT_LEAST_13["not normalised" if name.startswith("not") else "normalised"]
        lines.append(f"| {name} | {row['mean']:.2f} | {100 * row['share_5_to_9']:.0f}% | {row['at_least_13']} ({paper}) |")
    lines += ["", "Our reading of 'without normalisation' (eq. 28 with the gradient scaled to a largest component "
                  "of one) is ours: the paper does not say how the raw gradient (about 1e-7) is scaled.", "",
              "![Fig. 14](fig14_iterations.png)", ""]
    return lines
