"""Figures for people: PNG plots of flown trajectories (offline; no web assets)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from pilotcore.data.compatibility import Compatibility
from pilotcore.data.io import atomic_path
from pilotcore.data.schema import ObsIndex
from pilotcore.units import DEG_PER_RAD

FloatArray = npt.NDArray[np.float64]


def plot_flight(table: FloatArray, title: str, out: Path) -> Path:
    """Ground track and altitude, attitude, body rates and controls of one flight, as one PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = table[:, ObsIndex.T_S]
    fig = plt.figure(figsize=(12, 8), constrained_layout=True)
    grid = fig.add_gridspec(3, 2)
    ax3d = fig.add_subplot(grid[:2, 0], projection="3d")
    ax3d.plot(table[:, ObsIndex.PE_FT], table[:, ObsIndex.PN_FT], table[:, ObsIndex.H_FT])
    ax3d.set_xlabel("east (ft)")
    ax3d.set_ylabel("north (ft)")
    ax3d.set_zlabel("altitude (ft)")
    panels = [
        (grid[0, 1], "attitude (deg)", [(ObsIndex.PHI_RAD, "phi"), (ObsIndex.THETA_RAD, "theta"),
                                        (ObsIndex.ALPHA_RAD, "alpha")], DEG_PER_RAD),
        (grid[1, 1], "body rates (rad/s)", [(ObsIndex.P_RPS, "P"), (ObsIndex.Q_RPS, "Q"), (ObsIndex.R_RPS, "R")], 1.0),
        (grid[2, 1], "controls (deg)", [(ObsIndex.ELEVATOR_DEG, "elevator"), (ObsIndex.AILERON_DEG, "aileron"),
                                       (ObsIndex.RUDDER_DEG, "rudder")], 1.0),
    ]
    for cell, label, series, scale in panels:
        ax = fig.add_subplot(cell)
        for column, name in series:
            ax.plot(t, table[:, column] * scale, label=name)
        ax.set_ylabel(label)
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    ax = fig.add_subplot(grid[2, 0])
    ax.plot(t, table[:, ObsIndex.VT_FPS], label="vt (ft/s)")
    ax.plot(t, table[:, ObsIndex.NZ_G] * 100.0, label="nz x 100 (g)")
    ax.plot(t, table[:, ObsIndex.THROTTLE] * 1000.0, label="throttle x 1000")
    ax.set_xlabel("t (s)")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.suptitle(title)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png", dpi=80)
    plt.close(fig)
    return out


def plot_trajectories(tables: dict[str, FloatArray], title: str, out: Path) -> Path:
    """3-D flight paths of several policies flying the same maneuver from the same trim (paper-style)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(8, 6), constrained_layout=True)
    ax = fig.add_subplot(projection="3d")
    for label, table in tables.items():
        if len(table):
            ax.plot(table[:, ObsIndex.PE_FT], table[:, ObsIndex.PN_FT], table[:, ObsIndex.H_FT], label=label)
            ax.scatter(*table[-1, [ObsIndex.PE_FT, ObsIndex.PN_FT, ObsIndex.H_FT]], marker="x")
    ax.set_xlabel("east (ft)")
    ax.set_ylabel("north (ft)")
    ax.set_zlabel("altitude (ft)")
    ax.legend()
    ax.set_title(title)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png", dpi=80)
    plt.close(fig)
    return out


def plot_envelope(points: list[tuple[float, float]], pqr_mse: list[float], completed: list[bool], title: str,
                  out: Path) -> Path:
    """Heatmap of PQR-MSE (log scale) over the trim grid; completed cells marked with a dot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    vts, hs = sorted({p[0] for p in points}), sorted({p[1] for p in points})
    grid = np.full((len(hs), len(vts)), np.nan)
    for (vt, h), value in zip(points, pqr_mse, strict=True):
        grid[hs.index(h), vts.index(vt)] = value
    fig, ax = plt.subplots(figsize=(7, 4.5), constrained_layout=True)
    finite = grid[np.isfinite(grid) & (grid > 0)]
    norm = LogNorm(vmin=finite.min(), vmax=max(finite.max(), finite.min() * 1.01)) if finite.size else None
    image = ax.imshow(grid, origin="lower", aspect="auto", norm=norm, cmap="viridis")
    fig.colorbar(image, ax=ax, label="PQR-MSE (rad²/s²)")
    for (vt, h), done in zip(points, completed, strict=True):
        ax.text(vts.index(vt), hs.index(h), "●" if done else "✕", ha="center", va="center", color="white")
    ax.set_xticks(range(len(vts)), [f"{v:g}" for v in vts])
    ax.set_yticks(range(len(hs)), [f"{h:g}" for h in hs])
    ax.set_xlabel("trim airspeed (ft/s)")
    ax.set_ylabel("trim altitude (ft)")
    ax.set_title(f"{title}  (● completed, ✕ not)")
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png", dpi=80)
    plt.close(fig)
    return out


def plot_envelope_comparison(panels: dict[str, list[list[Any]]], title: str, out: Path) -> Path:
    """Side-by-side envelope maps (one panel per policy; rows vt, h, PQR-MSE, completed, off-grid): each trim a
    marker coloured by PQR-MSE (log scale), a dot where the maneuver was completed, a cross where not; off-grid
    (never trained on) trims outlined."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    values = [row[2] for rows in panels.values() for row in rows if np.isfinite(row[2]) and row[2] > 0]
    norm = LogNorm(vmin=min(values), vmax=max(max(values), min(values) * 1.01)) if values else None
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4.5), constrained_layout=True,
                             sharey=True, squeeze=False)
    scatter = None
    for ax, (name, rows) in zip(axes[0], panels.items(), strict=True):
        for completed in (True, False):
            picked = [r for r in rows if bool(r[3]) is completed]
            if not picked:
                continue
            edges = ["black" if len(r) > 4 and r[4] else "none" for r in picked]
            scatter = ax.scatter([r[0] for r in picked], [r[1] for r in picked], c=[r[2] for r in picked],
                                 norm=norm, cmap="viridis", s=260 if completed else 200,
                                 marker="o" if completed else "X", edgecolors=edges, linewidths=2)
        done = sum(bool(r[3]) for r in rows)
        ax.set_title(f"{name}: {done}/{len(rows)} completed")
        ax.set_xlabel("trim airspeed (ft/s)")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("trim altitude (ft)")
    if scatter is not None:
        fig.colorbar(scatter, ax=axes[0].tolist(), label="PQR-MSE (rad²/s²)")
    fig.suptitle(f"{title}  (● completed, ✖ not; black outline: off-grid trim)")
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png", dpi=80)
    plt.close(fig)
    return out


def plot_compatibility(result: Compatibility, title: str, out: Path) -> Path:
    """The residual of each data-compatibility check over time, one panel per check, one line per equation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(result.checks), 1, figsize=(10, 2.6 * len(result.checks)), constrained_layout=True)
    for ax, check in zip(np.atleast_1d(axes), result.checks, strict=True):
        parts = np.array_split(np.arange(len(check.residual)), max(len(check.parts), 1))
        for rows, label in zip(parts, check.parts or ("residual",), strict=True):
            ax.plot(check.t_s[rows], check.residual[rows], lw=0.8, label=label)
        ax.set_title(f"{check.name}: residual {check.residual_ratio:.1%} of the signal", fontsize=9)
        ax.legend(loc="upper right", fontsize=7)
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[-1].set_xlabel("t (s)")
    fig.suptitle(title)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png", dpi=80)
    plt.close(fig)
    return out
