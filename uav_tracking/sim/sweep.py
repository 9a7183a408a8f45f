"""Parameter sweeps: a grid of scenario settings, seeds 1..N at each point, one tidy CSV.

``uav-tracking sweep --config FILE --set KEY=V1,V2,... [--set ...] --runs N --out DIR`` runs the
cartesian product of the ``--set`` lists (each value read and validated exactly as ``--set
KEY=VALUE`` is elsewhere: :func:`~uav_tracking.sim.scenario.apply_settings` and the file's rules),
every point with seeds 1..N, through :func:`~uav_tracking.sim.montecarlo.run_missions` (so on a
fork pool or a Dask cluster, with the same results). It writes

- ``DIR/sweep.csv``: one row per run and UAV; the columns are the swept keys (the values as
  given), ``seed``, ``uav_id``, every per-UAV metric of the JSON metrics, then every team-level
  metric prefixed ``team_`` (the same on each UAV row of a run; nested ones flattened,
  ``team_iterations_mean``), then the wall-clock figures prefixed ``timing_`` (they vary from
  run to run of the same seed: ``timing_elapsed_s``, ``timing_solve_time_ms_mean``, ...);
  an empty cell is a metric without data (null in the JSON);
- ``DIR/figures/<metric>.png``: for each numeric metric (not the timings), its mean +- std over
  the runs (and, for a per-UAV metric, over the UAVs) against the first swept key, one line per
  combination of the other keys' values.

ROS-free; matplotlib (Agg) is imported only to draw the figures.
"""
from __future__ import annotations

import csv
import itertools
import math
from pathlib import Path
import re

from .scenario import ConfigError, load_scenario

CSV_NAME = "sweep.csv"
FIGURES = "figures"
MAX_POINTS = 10_000
MAX_RUNS = 100_000     # missions of one command (montecarlo --runs, a sweep in all): a day of this machine
_TEAM_SKIP = {"uavs", "seed", "missing_topics"}
_UAV_SKIP = {"id", "missing_topics"}
_TIMING = {"elapsed_s", "solve_time_ms"}


def split_values(key: str, text: str) -> list[str]:
    """``V1,V2,...`` split at the commas that are outside brackets and quotes (a YAML list or a
    quoted string stays one value)."""
    values, depth, quote, current = [], 0, None, []
    for char in text:
        if quote:
            quote = None if char == quote else quote
        elif char in "'\"":
            quote = char
        elif char in "[{":
            depth += 1
        elif char in "]}":
            depth = max(depth - 1, 0)
        elif char == "," and depth == 0:
            values.append("".join(current).strip())
            current = []
            continue
        current.append(char)
    values.append("".join(current).strip())
    if any(v == "" for v in values):
        raise ConfigError(f"--set {key}={text}: an empty value in the list (expected KEY=V1,V2,...)")
    return values


def parse_axes(settings) -> list[tuple[str, list[str]]]:
    """[(key, [value text, ...])] of the ``--set KEY=V1,V2,...`` options, in the order given."""
    if not settings:
        raise ConfigError("--set: a sweep needs at least one --set KEY=V1,V2,...")
    axes, seen = [], set()
    for setting in settings:
        key, equals, text = str(setting).partition("=")
        if not equals or not re.fullmatch(r"[A-Za-z0-9_]+(\.[A-Za-z0-9_]+)*", key, re.ASCII):
            raise ConfigError(f"--set {setting!r}: expected KEY=V1,V2,... with a dotted key, e.g. "
                              "safety.enabled=true,false")
        if key in seen:
            raise ConfigError(f"--set {key}: given twice (one --set per key, its values separated by commas)")
        if key == "seed":
            raise ConfigError("--set seed: a sweep runs seeds 1..N at every point itself (use --runs N)")
        seen.add(key)
        values = split_values(key, text)
        if len(set(values)) != len(values):
            raise ConfigError(f"--set {key}={text}: a value is listed twice")
        axes.append((key, values))
    return axes


class Grid:
    """The sweep's points (one value text per key) and their validated scenarios."""

    def __init__(self, config, settings):
        self.config = config
        self.axes = parse_axes(settings)
        self.keys = [key for key, _ in self.axes]
        size = math.prod(len(values) for _, values in self.axes)
        if size > MAX_POINTS:
            raise ConfigError(f"--set: {size} grid points, more than {MAX_POINTS}")
        for key, values in self.axes:        # each value alone first: the message names its key
            for value in values:
                load_scenario(config, settings=[f"{key}={value}"])
        self.points = list(itertools.product(*(values for _, values in self.axes)))
        self.scenarios = [load_scenario(config, settings=[f"{k}={v}" for k, v in zip(self.keys, point)])
                          for point in self.points]

    def tasks(self, runs: int) -> list:
        """(scenario, seed) of every run: point by point, seeds 1..runs."""
        if len(self.points) * runs > MAX_RUNS:
            raise ConfigError(f"--runs {runs}: {len(self.points)} grid points x {runs} runs is more than "
                              f"{MAX_RUNS} missions")
        return [(scenario, seed) for scenario in self.scenarios for seed in range(1, runs + 1)]


def _flatten(prefix: str, value, out: dict) -> None:
    """Scalars of ``value`` into ``out`` (dicts flattened with ``_``; lists left out)."""
    if isinstance(value, dict):
        for key, item in value.items():
            _flatten(f"{prefix}_{key}", item, out)
    elif not isinstance(value, (list, tuple)):
        out[prefix] = value


def tidy_rows(grid: Grid, runs: int, results) -> tuple[list[str], list[dict]]:
    """(columns, rows) of the tidy table: one row per run and UAV."""
    rows = []
    for n, (metrics, _series) in enumerate(results):
        point, seed = grid.points[n // runs], n % runs + 1
        team = {}
        for key, value in metrics.items():
            if key not in _TEAM_SKIP:
                _flatten(f"timing_{key}" if key in _TIMING else f"team_{key}", value, team)
        for uav in metrics["uavs"]:
            row = {**dict(zip(grid.keys, point)), "seed": seed, "uav_id": uav["id"]}
            for key, value in uav.items():
                if key not in _UAV_SKIP:
                    _flatten(key, value, row)
            row.update(team)
            rows.append(row)
    seen = {}
    for row in rows:
        seen.update(dict.fromkeys(row))
    fixed = [*grid.keys, "seed", "uav_id"]
    metrics = [c for c in seen if c not in fixed]
    columns = fixed + [c for c in metrics if not c.startswith(("team_", "timing_"))] \
        + [c for c in metrics if c.startswith("team_")] + [c for c in metrics if c.startswith("timing_")]
    return columns, rows


def _cell(value):
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float) and not math.isfinite(value):
        return ""
    return value


def write_csv(path, columns, rows) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(columns)
        for row in rows:
            writer.writerow([_cell(row.get(column)) for column in columns])


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def numeric_metrics(columns, rows, keys) -> list[str]:
    """The metric columns (not the keys, seed, uav_id, timings) that hold numbers and some data."""
    out = []
    for column in columns:
        if column in keys or column in ("seed", "uav_id") or column.startswith("timing_"):
            continue
        values = [row.get(column) for row in rows if row.get(column) is not None]
        if values and all(_is_number(v) for v in values):
            out.append(column)
    return out


def _axis_values(texts):
    """Numeric x positions of the first key's values if they all read as numbers, else None."""
    import yaml

    try:
        values = [yaml.safe_load(t) for t in texts]
    except yaml.YAMLError:
        return None
    return [float(v) for v in values] if all(_is_number(v) for v in values) else None


def plot_metrics(grid: Grid, rows, metrics, folder) -> list[Path]:
    """One PNG per metric: mean +- std over runs (and UAVs) vs the first swept key."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    first, first_values = grid.axes[0]
    others = grid.axes[1:]
    numeric_x = _axis_values(first_values)
    x = numeric_x if numeric_x is not None else list(range(len(first_values)))
    combos = list(itertools.product(*(values for _, values in others)))
    by_point = {}
    for row in rows:
        by_point.setdefault(tuple(row[k] for k in grid.keys), []).append(row)
    written = []
    for metric in metrics:
        team = metric.startswith("team_")
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        for j, combo in enumerate(combos):
            means, stds = [], []
            for value in first_values:
                point_rows = by_point.get((value, *combo), [])
                if team:                                   # one value per run (repeated per UAV)
                    point_rows = list({row["seed"]: row for row in point_rows}.values())
                data = np.array([row[metric] for row in point_rows if row.get(metric) is not None], dtype=float)
                data = data[np.isfinite(data)]
                means.append(float(data.mean()) if data.size else math.nan)
                stds.append(float(data.std()) if data.size else math.nan)
            label = ", ".join(f"{k}={v}" for (k, _), v in zip(others, combo)) or None
            if numeric_x is not None:
                ax.errorbar(x, means, yerr=stds, marker="o", capsize=3, label=label)
            else:                                          # categories: markers side by side, no line
                shift = (j - (len(combos) - 1) / 2) * min(0.3 / max(len(combos), 1), 0.08)
                ax.errorbar([p + shift for p in x], means, yerr=stds, marker="o", capsize=3,
                            linestyle="none", label=label)
        if numeric_x is None:
            ax.set_xticks(x, first_values)
        ax.set_xlabel(first)
        ax.set_ylabel(metric)
        over = "runs" if team else "runs and UAVs"
        ax.set_title(f"{metric} (mean ± std over {over})", fontsize=10)
        if others:
            ax.legend(fontsize=8)
        ax.grid(True, alpha=0.3)
        fig.tight_layout()
        path = folder / f"{re.sub(r'[^A-Za-z0-9_.-]', '_', metric)}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        written.append(path)
    return written


def run_sweep(config, settings, runs: int, out, workers: int = 1, progress=None, grid: Grid | None = None) -> dict:
    """Run the grid and write the CSV and the figures; {"csv", "figures", "rows", "points", "runs"}."""
    from .montecarlo import run_missions

    grid = grid or Grid(config, settings)
    results = run_missions(grid.tasks(runs), workers, progress)
    columns, rows = tidy_rows(grid, runs, results)
    out = Path(out)
    csv_path = out / CSV_NAME
    write_csv(csv_path, columns, rows)
    figures = plot_metrics(grid, rows, numeric_metrics(columns, rows, grid.keys), out / FIGURES)
    return {"csv": csv_path, "figures": figures, "rows": len(rows), "points": len(grid.points), "runs": runs,
            "columns": columns}
