"""Figures of runs (matplotlib, written to files; no screen needed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tdcr.plants.files import PNG_MAGIC, write_atomically


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | Path) -> Path:
    """Write a figure as PNG at exactly ``path`` (atomically) and close it."""
    plt = _pyplot()
    try:
        return write_atomically(path, lambda f: fig.savefig(f, format="png", dpi=110), replaces=PNG_MAGIC)
    finally:
        plt.close(fig)


def plot_run(path: str | Path, t_s: np.ndarray, tip_height_m: np.ndarray, tip_W: np.ndarray,
             tension_N: np.ndarray, backbones_W: list[np.ndarray], *, title: str = "") -> Path:
    """Tip height and tendon tension over time, backbone snapshots in 3D, and the tip's path seen from above."""
    plt = _pyplot()
    fig = plt.figure(figsize=(12, 8), constrained_layout=True)
    ax_h = fig.add_subplot(2, 2, 1)
    ax_t = fig.add_subplot(2, 2, 3)
    ax_3d = fig.add_subplot(2, 2, 2, projection="3d")
    ax_top = fig.add_subplot(2, 2, 4)
    ax_h.plot(t_s, 1e3 * tip_height_m, color="tab:orange")
    ax_h.set(xlabel="time (s)", ylabel="tip height above straight (mm)", title="tip height (truth)")
    for k in range(tension_N.shape[1]):
        ax_t.plot(t_s, tension_N[:, k], label=f"tendon {k}")
    ax_t.set(xlabel="time (s)", ylabel="tension (N)", title="tendon tension (truth)")
    ax_t.legend(loc="upper right", fontsize=8)
    cmap = plt.get_cmap("viridis")
    for i, p in enumerate(backbones_W):
        c = cmap(i / max(1, len(backbones_W) - 1))
        ax_3d.plot(1e3 * p[:, 0], 1e3 * p[:, 1], 1e3 * p[:, 2], "-o", ms=2.5, color=c)
    ax_3d.plot(1e3 * tip_W[:, 0], 1e3 * tip_W[:, 1], 1e3 * tip_W[:, 2], ":", color="k", lw=0.8)
    reach = 1e3 * max(0.05, float(np.max(np.abs(np.concatenate(backbones_W + [tip_W])))))
    ax_3d.set(xlim=(-reach, reach), ylim=(-reach, reach), zlim=(-reach, 0.2 * reach),
              xlabel="x (mm)", ylabel="y (mm)", zlabel="z (mm)", title="backbone every 5 s, tip path dotted")
    ax_top.plot(1e3 * tip_W[:, 0], 1e3 * tip_W[:, 1], color="k", lw=0.8)
    ax_top.set(xlim=(-reach, reach), ylim=(-reach, reach), aspect="equal", xlabel="x (mm)", ylabel="y (mm)",
               title="tip path from above")
    fig.suptitle(title)
    path = Path(path)
    return save_figure(fig, path)


def plot_evaluation(path: str | Path, trials: dict) -> Path:
    """Like the paper's Fig. 5: per scenario, backbones at three instants (top) and backbone RMSE over time (bottom).

    ``trials``: scenario -> {variant: Aligned} for one trial each.
    """
    plt = _pyplot()
    names = list(trials)
    fig, ax = plt.subplots(2, len(names), figsize=(4.2 * len(names), 7.5), constrained_layout=True, squeeze=False)
    styles = {"fused": ("tab:orange", "-"), "quaternion": ("tab:blue", "-"), "magnetic": ("k", "--"),
              "accel-quat": ("tab:green", "-."), "accel": ("tab:red", ":")}
    for c, name in enumerate(names):
        variants = trials[name]
        first = next(iter(variants.values()))
        # the plane of the motion: z and the truth's dominant horizontal direction
        xy = first.truth_backbone_W[:, -1, :2]
        w, v = np.linalg.eigh(np.cov((xy - xy.mean(axis=0)).T) + 1e-12 * np.eye(2))
        h = np.r_[v[:, -1], 0.0]
        picks = np.linspace(0, len(first.t_s) - 1, 3).astype(int)
        for k, i in enumerate(picks):
            p = first.truth_backbone_W[i]
            ax[0, c].plot(1e3 * (p @ h), 1e3 * p[:, 2], "-o", color="0.2", ms=2.5, lw=2.0 - 0.5 * k,
                          label="truth" if k == 0 else None)
            for vname, a in variants.items():
                if vname.startswith("accel"):
                    continue  # saturated: they would only fill the panel
                col, ls = styles.get(vname, ("0.5", "-"))
                q = a.backbone_W[i]
                ax[0, c].plot(1e3 * (q @ h), 1e3 * q[:, 2], ls, color=col, lw=1.2, label=vname if k == 0 else None)
        ax[0, c].set(title=name, xlabel="along the motion (mm)", ylabel="z (mm)", aspect="equal")
        for vname, a in variants.items():
            col, ls = styles.get(vname, ("0.5", "-"))
            rmse = 1e3 * np.sqrt(np.mean(a.point_errors_m() ** 2, axis=1))
            ax[1, c].semilogy(a.t_s, np.maximum(rmse, 1e-2), ls, color=col, label=vname)
            ax[1, c].annotate(f"{rmse[-1]:.1f}", (a.t_s[-1], max(rmse[-1], 1e-2)), fontsize=7, color=col)
        ax[1, c].set(xlabel="time (s)", ylabel="backbone RMSE (mm)")
    ax[0, 0].legend(fontsize=7)
    ax[1, 0].legend(fontsize=7)
    path = Path(path)
    return save_figure(fig, path)


def plot_height_hold(path: str | Path, t_s: np.ndarray, h_est_m: np.ndarray, h_true_m: np.ndarray,
                     v_rad_s: np.ndarray, target_m: float, load_at_s: float | None, *, title: str = "",
                     h_mocap_m: np.ndarray | None = None) -> Path:
    """Like the paper's Fig. 6(b)(iii): target, estimated and true tip height over time (and the motion-capture
    reference's, ``h_mocap_m``, NaN where it did not see the tip), the load marked, with the spool velocity below."""
    plt = _pyplot()
    fig, (ax_h, ax_v) = plt.subplots(2, 1, figsize=(8, 6), sharex=True, height_ratios=[3, 1], constrained_layout=True)
    ax_h.axhline(1e3 * target_m, color="gray", ls="--", lw=1, label="target")
    ax_h.fill_between(t_s, 1e3 * target_m - 2, 1e3 * target_m + 2, color="gray", alpha=0.15, label="+-2 mm")
    ax_h.plot(t_s, 1e3 * h_est_m, color="tab:orange", label="estimated (fused)")
    if np.all(np.isfinite(h_true_m)):
        ax_h.plot(t_s, 1e3 * h_true_m, color="black", lw=1, label="true")
    if h_mocap_m is not None:
        ax_h.plot(t_s, 1e3 * h_mocap_m, color="tab:green", lw=1, ls="--", label="motion capture (simulated)")
    for ax in (ax_h, ax_v):
        if load_at_s is not None:
            ax.axvline(load_at_s, color="tab:red", lw=1, ls=":")
    if load_at_s is not None:
        ax_h.annotate("500 g load", (load_at_s, 1e3 * target_m), xytext=(4, -30), textcoords="offset points",
                      color="tab:red", fontsize=8)
    ax_h.set(ylabel="tip height above straight (mm)", title=title or "height hold")
    ax_h.legend(loc="lower right", fontsize=8)
    ax_v.plot(t_s, v_rad_s, color="tab:blue")
    ax_v.set(xlabel="time (s)", ylabel="spool velocity (rad/s)")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_figure(fig, path)


def plot_identified_models(path: str | Path, models: dict) -> Path:
    """The MPC's reduced models side by side (e.g. identified from the estimate and from truth): the height map
    g(s) with its lag and dead time, and each joint's bend against the pull."""
    plt = _pyplot()
    fig, (ax_h, ax_b) = plt.subplots(1, 2, figsize=(12, 4.5), constrained_layout=True)
    styles = ["-", "--", ":", "-."]
    for k, (label, m) in enumerate(models.items()):
        hm, bm = m.height_map, m.bend_map
        ax_h.plot(hm.spool_rad, 1e3 * hm.height_m, styles[k % 4], color="black",
                  label=f"{label}: tau {hm.lag_s:.2f} s, dead time {hm.dead_time_s:.2f} s")
        for j in range(bm.n_joints):
            ax_b.plot(bm.pull_rad, np.degrees(bm.bend_rad[:, j]), styles[k % 4], color=plt.cm.viridis(j / max(1, bm.n_joints - 1)),
                      label=(f"{label}" if j == bm.n_joints - 1 else None))
    ax_h.set(xlabel="spool position from the reference s (rad)", ylabel="tip height g(s) (mm)", title="height map")
    ax_b.set(xlabel="pull (rad)", ylabel="joint bend (deg)", title="bend map (joint 1 dark ... tip light)")
    ax_h.legend(fontsize=8)
    ax_b.legend(fontsize=8)
    return save_figure(fig, path)
