"""Figures in the manner of the paper's Figs. 3-7, from a :class:`MissionRecord`."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .metrics import bearings, crlb_series  # noqa: E402


def _save(figure, path: Path) -> Path:
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path


def plot_mission(record, scenario, out_dir) -> list[Path]:
    """Write trajectories, commands, distance, phase and CRLB figures; returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t = record.times
    rd = scenario.standoff_radius
    label = f"{record.method.upper()}, seed {record.seed}"
    paths = []

    fig, axes = plt.subplots(1, 2, figsize=(12, 5.5))
    ax = axes[0]
    ax.plot(record.target[:, 0], record.target[:, 1], "k-", lw=1.5, label="target (truth)")
    for i, uav_id in enumerate(record.uav_ids):
        ax.plot(record.states[:, i, 0], record.states[:, i, 1], lw=1, label=f"UAV {uav_id}")
    ax.plot(record.estimates[:, 0, 0], record.estimates[:, 0, 1], "k:", lw=0.8, label="fused estimate (UAV 1)")
    circle = plt.Circle(record.target[-1], rd, fill=False, ls="--", color="grey", label="standoff circle (last)")
    ax.add_patch(circle)
    ax.set_aspect("equal")
    ax.set(xlabel="x (m, east)", ylabel="y (m, north)", title=f"Trajectories ({label})")
    ax.legend(fontsize=8)
    ax = axes[1]
    for i, uav_id in enumerate(record.uav_ids):
        relative = record.states[:, i, :2] - record.target
        ax.plot(relative[:, 0], relative[:, 1], lw=0.8, label=f"UAV {uav_id}")
    ax.add_patch(plt.Circle((0, 0), rd, fill=False, ls="--", color="grey"))
    ax.plot(0, 0, "k*", ms=10)
    ax.set_aspect("equal")
    ax.set(xlabel="x - x_t (m)", ylabel="y - y_t (m)", title="Relative to the real target")
    ax.legend(fontsize=8)
    paths.append(_save(fig, out / "trajectories.png"))

    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for i, uav_id in enumerate(record.uav_ids):
        axes[0].plot(t, record.commands[:, i, 0], lw=0.8, label=f"UAV {uav_id}")
        axes[1].plot(t, np.degrees(record.commands[:, i, 1]), lw=0.8, label=f"UAV {uav_id}")
    axes[0].set(ylabel="speed command (m/s)", title=f"Commands ({label})")
    axes[1].set(ylabel="turn-rate command (deg/s)", xlabel="time (s)")
    axes[0].legend(fontsize=8)
    paths.append(_save(fig, out / "commands.png"))

    fig, ax = plt.subplots(figsize=(10, 4))
    distances = np.linalg.norm(record.states[:, :, :2] - record.target[:, None, :], axis=2)
    for i, uav_id in enumerate(record.uav_ids):
        ax.plot(t, distances[:, i], lw=0.9, label=f"UAV {uav_id}")
    ax.axhline(rd, color="grey", ls="--", lw=0.8, label="r_d")
    ax.set(xlabel="time (s)", ylabel="distance to target (m)", title=f"Distance ({label})")
    ax.legend(fontsize=8)
    paths.append(_save(fig, out / "distance.png"))

    fig, ax = plt.subplots(figsize=(10, 4))
    phases = bearings(record)
    if len(record.uav_ids) >= 2:
        for i in range(len(record.uav_ids) - 1):
            difference = np.degrees(np.abs(np.angle(np.exp(1j * (phases[:, i] - phases[:, i + 1])))))
            ax.plot(t, difference, lw=0.9, label=f"UAV {record.uav_ids[i]} - UAV {record.uav_ids[i + 1]}")
        if len(record.uav_ids) == 2:
            ax.axhline(90.0, color="grey", ls="--", lw=0.8, label="90 deg")
    ax.set(xlabel="time (s)", ylabel="phase difference (deg)", title=f"Phase difference ({label})")
    ax.legend(fontsize=8)
    paths.append(_save(fig, out / "phase.png"))

    fig, ax = plt.subplots(figsize=(10, 4))
    ax.semilogy(t, crlb_series(record, scenario.team), lw=1)
    ax.set(xlabel="time (s)", ylabel="CRLB trace (m^2)", title=f"CRLB at the true target ({label})")
    paths.append(_save(fig, out / "crlb.png"))
    return paths
