"""The hardware loop over ptys: from a sensor packet's arrival to the servo command written.

``tdcr emulate`` runs in its own process (the robot, N = 9, in real time behind both emulators); this process
runs the env on a RobotPlant with the fused observer and the PID, as ``tdcr height-hold --plant hardware``
does. The latency of each control step is measured by the plant: from the moment the reader thread got the
bytes that completed the attitude frame to the return of the Goal Velocity sync write that followed it
(the observer's update, the policy and the write; the queue hand-over between the threads included).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import tempfile

import numpy as np


def hardware_loop_latency(quick: bool = False) -> list[dict]:
    from tdcr.ctrl.env import TendonRobotEnv
    from tdcr.ctrl.pid import HeightPID
    from tdcr.estimation.calibration import RobotCalibration
    from tdcr.estimation.joint_model import JointModel
    from tdcr.plants.hardware.plant import RobotPlant
    from tdcr.plants.robot import RobotConfig

    config = RobotConfig(n_modules=9)
    steps = 300 if quick else 1000
    with tempfile.TemporaryDirectory(prefix="tdcr-bench-") as folder:
        emu = subprocess.Popen([sys.executable, "-m", "tdcr.experiments.cli", "emulate", "--modules", "9", "--json",
                                "--no-load", "--files-out", folder, "--seconds", str(steps * 0.08 + 60)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            line = emu.stdout.readline()
            if not line:
                raise RuntimeError(f"bench: tdcr emulate did not start: {emu.stderr.read()}")
            info = json.loads(line)
            plant = RobotPlant(config, servo_port=info["servo_port"], sensor_port=info["sensor_port"])
            env = TendonRobotEnv("height", config=config, plant=plant, joint_model=JointModel.load(info["joint_model"]),
                                 calibration=RobotCalibration.load(info["calibration"], config.n_boards),
                                 target_height_m=0.040, active_tendons=(0,))
            pid = HeightPID(tendon=0, n_tendons=config.tendons.count, target_m=0.040)
            try:
                obs, _ = env.reset(seed=0)
                plant.latencies_s.clear()  # the control steps only
                for _ in range(steps):
                    obs, _, terminated, _, info = env.step(pid.act(obs))
                    if terminated:
                        raise RuntimeError(f"bench: the hardware loop terminated after {len(plant.latencies_s)} of "
                                           f"{steps} steps ({info.get('terminated_because')}): no figure from a "
                                           "faulted run")
            finally:
                env.close()
            lat_ms = 1e3 * np.array(plant.latencies_s)
        finally:
            emu.send_signal(signal.SIGINT)
            emu.wait(timeout=30)
    unit = f"ms, frame arrival to Goal Velocity written, N = 9, fused + PID over ptys, {len(lat_ms)} steps"
    return [{"name": "hardware_loop_latency_ms_p99", "value": float(np.percentile(lat_ms, 99)), "unit": unit},
            {"name": "hardware_loop_latency_ms_median", "value": float(np.median(lat_ms)), "unit": unit}]
