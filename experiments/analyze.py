"""tdcr analyze: the height loop linearized at the hanging and curled operating points (python-control)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tdcr.plants.files import output_dir, output_file
from tdcr.plants.robot import RobotConfig


def run(*, n_modules: int = 8, gains=None, out_dir: str | Path | None = "runs/analyze", robot: int = 0) -> dict:
    """Margins and step-response figures of the default (or given) PID at each operating point; a figure."""
    from tdcr.ctrl.analysis import analyze, operating_points, pid_tf, plant_tf, reference_response
    from tdcr.experiments.sim_robot import sim_identified_model
    from tdcr.ctrl.mpc import frame_period_s
    from tdcr.ctrl.pid import PIDGains

    out = output_file(Path(output_dir(out_dir, "out")) / "analysis.png", "out") if out_dir is not None else None
    config = RobotConfig(n_modules=n_modules)
    gains = gains or PIDGains()
    height_map = sim_identified_model(config, robot=robot).height_map
    # the loop's dead time: one control period, plus what the excitation measured between spool and estimate
    dead_time = frame_period_s(config) + height_map.dead_time_s
    rows = analyze(height_map, gains, dead_time)
    result = {"n_modules": n_modules, "lag_s": height_map.lag_s, "dead_time_s": round(dead_time, 4),
              "identified_dead_time_s": height_map.dead_time_s,
              "gains": {"kp": gains.kp, "ki": gains.ki, "kd": gains.kd}, "operating_points": rows}
    if out is not None:
        import control

        from tdcr.experiments.plots import _pyplot, save_figure

        plt = _pyplot()
        fig, (ax_mag, ax_ph, ax_step) = plt.subplots(3, 1, figsize=(8, 10), constrained_layout=True)
        w = np.logspace(-2, 2, 400)
        t = np.linspace(0, 15, 1500)
        for op in operating_points(height_map):
            G = plant_tf(op.slope_m_per_rad, height_map.lag_s, dead_time)
            L = pid_tf(gains) * G
            mag, phase, _ = control.frequency_response(L, w)
            ax_mag.semilogx(w, 20 * np.log10(np.abs(mag)), label=op.name)
            ax_ph.semilogx(w, np.degrees(np.unwrap(phase)), label=op.name)
            resp = control.step_response(reference_response(G, gains), t)
            ax_step.plot(resp.time, np.squeeze(resp.outputs), label=op.name)
        ax_mag.axhline(0, color="gray", lw=0.8)
        ax_ph.axhline(-180, color="gray", lw=0.8)
        ax_mag.set(ylabel="|L| (dB)", title=f"PID loop L = C G (k_p {gains.kp:g}, k_i {gains.ki:g}, k_d {gains.kd:g})")
        ax_ph.set(ylabel="phase of L (deg)", xlabel="frequency (rad/s)")
        ax_step.set(xlabel="time (s)", ylabel="h / h* (step of the target)", title="closed-loop step response")
        for ax in (ax_mag, ax_ph, ax_step):
            ax.legend(fontsize=8)
        result["outputs"] = [str(save_figure(fig, out))]
    return result
