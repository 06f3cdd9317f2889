"""The twist gate (estimation/fused.py, GATE_TWIST_RAD): no fix is taken from a joint the chain measures twisted.

The joint model assumes joints that do not twist (paper, Joint Model and Training). In ``3d-hand`` the hand's
twist torque turns the simulated joints 5-20 deg about their axes; the receiver's magnetometer, 3.6 mm off
the axis, then sits elsewhere in the coil's field and the fixes err by 4-9 deg (median) where the chain errs
by 1-3. Untwisting the measured field by the true twist does not mend them (with the joint model trained
before each rig session spanned the cap, it moved this trial's fused RMSE from 6.9 to 6.7-7.5 mm, by the
sign taken): the fix must be refused, not corrected.

Measured on ``3d-hand`` seed 4000, robot 0, scored after the 45 s window as ``tdcr evaluate`` scores it
(backbone RMSE): see the test's docstring.
"""

from __future__ import annotations

import numpy as np
import pytest

import tdcr.estimation.fused as fused_module
from tdcr.estimation.observers import make_observer
from tdcr.experiments.metrics import score
from tdcr.experiments.sim_robot import sim_calibration, sim_joint_model
from tdcr.plants.measurements import GroundTruth
from tdcr.plants.sim import scenarios

INIT_S = 45.0
SEED = 4000


@pytest.fixture(scope="module")
def hand(config):
    model = sim_joint_model(config)
    calibration = sim_calibration(config, model, robot=0)
    sc = scenarios.build("3d-hand", config, SEED)
    plant = sc.make_plant(config, SEED, robot_seed=0)
    records = [r for frame in sc.frames(plant, INIT_S + 20.0) for r in frame]
    truth = [r for r in records if isinstance(r, GroundTruth) and r.t_s >= INIT_S]
    return model, calibration, records, truth


def run(name, config, hand):
    model, calibration, records, truth = hand
    obs = make_observer(name, config, joint_model=model, calibration=calibration, init_s=INIT_S - 1.0)
    est = [e for r in records if (e := obs.update(r)) is not None and e.t_s >= INIT_S]
    return score(est, truth).backbone_rmse_mm, obs


def test_twisted_joints_give_no_fixes_and_fused_stays_with_the_chain(config, hand, monkeypatch):
    """Measured: chain 6.41 mm; fused with the gate 6.32 mm (63 of 68 pulses refused for twist), without it
    6.84 mm (66 fixes taken, 7 % worse than the chain). The bounds: with the gate within 2 % of the chain,
    without it at least 4 % worse (the control: the gate is what keeps fused with the chain here)."""
    chain, _ = run("quaternion", config, hand)
    gated, obs = run("fused", config, hand)
    monkeypatch.setattr(fused_module, "GATE_TWIST_RAD", np.inf)
    ungated, obs_off = run("fused", config, hand)
    print(f"\n3d-hand seed {SEED}: chain {chain:.3f} mm, fused {gated:.3f} mm (gated {obs.fixes_gated}, "
          f"{obs.fix_count} fixes), without the twist gate {ungated:.3f} mm ({obs_off.fix_count} fixes)")
    pulses = obs.fix_count + sum(obs.fixes_gated.values())
    assert obs.fixes_gated["twist"] > 0.6 * pulses
    assert obs_off.fixes_gated["twist"] == 0 and obs_off.fix_count > 0.8 * pulses
    assert gated <= 1.02 * chain
    assert ungated >= 1.04 * chain


def test_an_untwisted_curl_reads_no_twist_where_the_earth_field_follows_the_origins(config, monkeypatch):
    """A 3d curl has no twist torque: the joints twist only by their hinge pairs' own b^2/4. Where both boards'
    origins are followed on the Earth field, the twist the gate reads is that, to the chain's heading noise,
    although the boards' origins drift apart by up to 19 deg over the run (0.65 % of ~1600 deg of travel at
    the tip). Measured (3d-curl seed 3000, robot 0, one shared origin): |twist| - b^2/4 at most 2.65 deg,
    p95 1.96 deg, under the gate's 3 deg; with the window's drift taken the wrong way round (the capture's
    origins as the window's end less its drift, right for origins fitted at the window's end but not for
    one shared origin) up to 10.4 deg, and 4 fixes refused."""
    model = sim_joint_model(config)
    calibration = sim_calibration(config, model, robot=0)
    sc = scenarios.build("3d-curl", config, 3000)
    plant = sc.make_plant(config, 3000, robot_seed=0)
    records = [r for frame in sc.frames(plant, INIT_S + 20.0) for r in frame]
    read = []
    real = fused_module.FusedObserver._twist_rad

    def spy(self, j, t_s):
        twist = real(self, j, t_s)
        if self._drift is not None and np.all(self._drift.measured[j:j + 2]):
            bend = float(fused_module.joint_bends_rad(self._u_q)[j])
            read.append(np.degrees(twist - bend**2 / 4.0))
        return twist

    monkeypatch.setattr(fused_module.FusedObserver, "_twist_rad", spy)
    obs = make_observer("fused", config, joint_model=model, calibration=calibration, init_s=INIT_S - 1.0)
    for r in records:
        obs.update(r)
    read = np.array(read)
    print(f"\n3d-curl: {len(read)} pulses read, |twist| - b^2/4 p95 {np.percentile(read, 95):.2f}, max {read.max():.2f} "
          f"deg ({obs.headings_found}); gated {obs.fixes_gated}")
    assert obs.headings_found == "shared" and len(read) > 40
    assert np.max(read) < fused_module.GATE_TWIST_RAD * 180 / np.pi
