"""Figures for people: PNG plots of flown trajectories (offline; no web assets)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt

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
