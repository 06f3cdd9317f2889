"""Figures of runs (matplotlib, written to files; no screen needed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_run(path: str | Path, t_s: np.ndarray, tip_height_m: np.ndarray, tip_W: np.ndarray,
             tension_N: np.ndarray, backbones_W: list[np.ndarray], *, title: str = "") -> Path:
    """Tip height and tendon tension over time, and backbone snapshots in x-z and y-z."""
    plt = _pyplot()
    fig, ax = plt.subplots(2, 2, figsize=(11, 7.5), constrained_layout=True)
    ax[0, 0].plot(t_s, 1e3 * tip_height_m, color="tab:orange")
    ax[0, 0].set(xlabel="time (s)", ylabel="tip height above straight (mm)", title="tip height (truth)")
    for k in range(tension_N.shape[1]):
        ax[1, 0].plot(t_s, tension_N[:, k], label=f"tendon {k}")
    ax[1, 0].set(xlabel="time (s)", ylabel="tension (N)", title="tendon tension (truth)")
    ax[1, 0].legend(loc="upper right", fontsize=8)
    cmap = plt.get_cmap("viridis")
    for i, p in enumerate(backbones_W):
        c = cmap(i / max(1, len(backbones_W) - 1))
        ax[0, 1].plot(1e3 * p[:, 0], 1e3 * p[:, 2], "-o", ms=2.5, color=c)
        ax[1, 1].plot(1e3 * p[:, 1], 1e3 * p[:, 2], "-o", ms=2.5, color=c)
    ax[0, 1].plot(1e3 * tip_W[:, 0], 1e3 * tip_W[:, 2], ":", color="k", lw=0.8)
    ax[1, 1].plot(1e3 * tip_W[:, 1], 1e3 * tip_W[:, 2], ":", color="k", lw=0.8)
    ax[0, 1].set(xlabel="x (mm)", ylabel="z (mm)", title="backbone every 5 s (x-z), tip path dotted", aspect="equal")
    ax[1, 1].set(xlabel="y (mm)", ylabel="z (mm)", title="backbone every 5 s (y-z)", aspect="equal")
    fig.suptitle(title)
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
