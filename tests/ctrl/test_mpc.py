"""The tip-height MPC on its own model: constraints hold, the target is reached without overshoot, and a
failed or late solve falls back to a safe command that is counted."""

import numpy as np
import pytest

from tdcr.ctrl.height_model import HeightMap
from tdcr.ctrl.mpc import HeightMPC, frame_period_s
from tdcr.plants.robot import RobotConfig

CFG = RobotConfig(n_modules=8)
GRID = np.linspace(0.0, 6.0, 31)
MAP = HeightMap(GRID, 0.004 * GRID**2, lag_s=0.05)   # slack-like flat start, then steepening


def model_plant(mpc, steps, h0=0.0, s0=0.0, offset=0.0):
    """The MPC's own model as the plant: one frame of dead time, the lag, a constant offset."""
    dt, a = mpc.dt, mpc.dt / (MAP.lag_s + mpc.dt)
    h, s, v_sent, hs, vs = h0, s0, 0.0, [], []
    for _ in range(steps):
        v = mpc.command(h, s)
        s += dt * v_sent                 # the command sent last frame acts now
        h += a * (float(MAP.height(s)) + offset - h)
        v_sent = v
        hs.append(h)
        vs.append(v)
    return np.array(hs), np.array(vs)


def test_frame_period_is_the_papers():
    assert frame_period_s(RobotConfig()) == pytest.approx(0.060, abs=1e-3)     # 16.7 Hz at N = 9
    assert frame_period_s(CFG) == pytest.approx(0.054, abs=1e-3)


def test_reaches_the_target_on_its_model_without_overshoot_within_the_limits():
    mpc = HeightMPC(CFG, target_m=0.040, height_map=MAP)
    h, v = model_plant(mpc, 120)
    s_needed = np.sqrt(0.040 / 0.004)
    assert h.max() < 0.040 + 0.0006                                   # the soft ceiling: 0.5 mm
    assert abs(h[-1] - 0.040) < 2e-4
    reach = np.argmax(h > 0.038) * mpc.dt
    assert s_needed / mpc.v_max < reach < s_needed / mpc.v_max + 1.5  # near the velocity limit
    assert np.all(np.abs(v) <= mpc.v_max + 1e-6)
    assert np.all(np.abs(np.diff(np.concatenate([[0.0], v]))) <= mpc.a_max * mpc.dt + 1e-6)
    assert mpc.stats["failures"] == 0 and mpc.stats["solves"] == 120


def test_an_offset_like_a_load_is_taken_out_by_the_disturbance_estimate():
    mpc = HeightMPC(CFG, target_m=0.030, height_map=MAP)
    h, _ = model_plant(mpc, 200, offset=-0.010)   # the map reads 10 mm high (a load)
    assert abs(h[-1] - 0.030) < 3e-4


def test_never_unwinds_past_neutral():
    mpc = HeightMPC(CFG, target_m=0.020, height_map=MAP)
    assert mpc.command(0.050, 0.0) == 0.0     # above target at neutral: it may only wait
    h, v = model_plant(mpc, 60, h0=0.0, s0=0.0, offset=0.03)
    assert np.all(v >= -1e-9)


def test_late_or_failed_solves_fall_back_to_a_safe_command_and_are_counted():
    mpc = HeightMPC(CFG, target_m=0.040, height_map=MAP, budget_s=0.0)
    mpc.v_rad_s = 2.0
    v = [mpc.command(0.01, 1.0) for _ in range(5)]
    step = mpc.a_max * mpc.dt
    np.testing.assert_allclose(v, [max(0.0, 2.0 - step * (k + 1)) for k in range(5)], atol=1e-9)
    assert mpc.stats["overruns"] == 5 and mpc.stats["failures"] == 0

    # on a simulated plant's clock a late solve is still on time: kept, and counted
    kept = HeightMPC(CFG, target_m=0.040, height_map=MAP, budget_s=0.0, deadline="count")
    ontime = HeightMPC(CFG, target_m=0.040, height_map=MAP)
    for m in (kept, ontime):
        m.v_rad_s = 2.0
    assert [kept.command(0.01, 1.0) for _ in range(5)] == [ontime.command(0.01, 1.0) for _ in range(5)]
    assert kept.stats["overruns"] == 5 and kept.stats["deadline"] == "count" and ontime.stats["overruns"] == 0
    with pytest.raises(ValueError, match="expected deadline 'wall'"):
        HeightMPC(CFG, height_map=MAP, deadline="soon")

    mpc = HeightMPC(CFG, target_m=0.040, height_map=MAP)

    def broken(*args):
        raise RuntimeError("solver crashed")

    mpc._solver = broken
    assert mpc.command(0.01, 1.0) == 0.0 and mpc.stats["failures"] == 1


def test_bad_input_is_rejected():
    with pytest.raises(ValueError, match="expected a tendon index"):
        HeightMPC(CFG, tendon=7, height_map=MAP)
    with pytest.raises(ValueError, match="expected a finite height"):
        HeightMPC(CFG, height_map=MAP).command(float("nan"), 0.0)
    with pytest.raises(ValueError, match="increasing spool positions"):
        HeightMap(np.array([0.0, 1.0, 1.0]), np.zeros(3), 0.1)


def _bend_map():
    from tdcr.ctrl.shape_model import BendMap

    pulls = np.linspace(0.0, 5.0, 26)
    cfg = RobotConfig()
    # slack up to 0.5 rad, then bends growing toward the tip
    profile = np.linspace(0.3, 1.0, cfg.n_modules)
    bends = np.radians(5.0) * np.clip(pulls - 0.5, 0.0, None)[:, None] * profile[None, :]
    return cfg, BendMap(pulls, np.minimum(bends, np.radians(30.0)), cfg.pivot_spacing_m)


def test_shape_mpc_reaches_a_shape_of_its_model_with_mirrored_pairs():
    from tdcr.ctrl.mpc import ShapeMPC

    cfg, bm = _bend_map()
    mpc = ShapeMPC(cfg, bend_map=bm)
    mpc.target_W = bm.backbone(2.5, -1.5)
    spool, sent = np.zeros(4), np.zeros(4)
    for _ in range(80):
        a = ShapeMPC.pulls(spool)
        v = mpc.command(bm.backbone(*a), spool)
        assert v[0] == pytest.approx(-v[2]) and v[1] == pytest.approx(-v[3])   # each antagonist pays out
        assert np.all(np.abs(v) <= mpc.v_max + 1e-9)
        spool = spool + mpc.dt * sent            # one frame of dead time
        sent = v
    err = np.linalg.norm(bm.backbone(*ShapeMPC.pulls(spool))[1:] - mpc.target_W[1:], axis=1)
    assert np.sqrt(np.mean(err**2)) < 5e-4
    np.testing.assert_allclose(ShapeMPC.pulls(spool), [2.5, -1.5], atol=0.05)
    assert mpc.stats["failures"] == 0


def test_shape_model_sees_through_the_slack_and_bends_toward_the_pulled_tendon():
    cfg, bm = _bend_map()
    J = bm.jacobian(0.0, 0.0)
    assert J[-1, 0, 0] > 0 and abs(J[-1, 1, 0]) < 1e-12      # pair x moves the tip along +x only
    assert J[-1, 1, 1] > 0 and abs(J[-1, 0, 1]) < 1e-12      # pair y along +y
    tip = bm.backbone(3.0, 0.0)[-1]
    assert tip[0] > 0 and abs(tip[1]) < 1e-12
    np.testing.assert_allclose(np.linalg.norm(np.diff(bm.backbone(2.0, 1.0), axis=0), axis=1), cfg.pivot_spacing_m)


def test_shape_mpc_in_the_simulated_robot_reaches_a_reachable_target():
    import gymnasium as gym

    import tdcr.ctrl  # noqa: F401
    from tdcr.ctrl.mpc import ShapeMPC

    env = gym.make("tdcr/ShapeHold-v0")
    obs, info = env.reset(seed=1)
    mpc = ShapeMPC(env.unwrapped.config, bend_map=env.unwrapped._model.bend_map)  # identified from the estimate
    target = obs["target_backbone_m"]

    def rmse(p):
        return float(np.sqrt(np.mean(np.sum((np.asarray(p)[1:] - target[1:]) ** 2, axis=1))))

    start = rmse(info["true_backbone_m"])
    for _ in range(100):
        obs, _, terminated, _, info = env.step(mpc.act(obs))
        assert not terminated
    assert start > 0.02 and rmse(info["true_backbone_m"]) < 0.004     # from centimetres to a few mm, on the truth
    assert mpc.stats["failures"] == 0
    env.close()


def test_batched_shape_model_equals_a_joint_by_joint_reference():
    """backbones() composes the joints for many shapes at once; one shape at a time, joint by joint, agrees."""
    from scipy.spatial.transform import Rotation

    _, bm = _bend_map()

    def reference(a_x, a_y):
        def theta(a):
            return np.sign(a) * np.array([np.interp(abs(a), bm.pull_rad, bm.bend_rad[:, j]) for j in range(bm.n_joints)])

        R, u = Rotation.identity(), []
        for w in np.outer(theta(a_x), [0, -1.0, 0]) + np.outer(theta(a_y), [1.0, 0, 0]):
            R = R * Rotation.from_rotvec(w)
            u.append(R.apply([0, 0, -1.0]))
        return np.vstack([np.zeros(3), bm.pivot_spacing_m * np.cumsum(u, axis=0)])

    pulls = np.array([[0.0, 0.0], [1.3, -2.2], [-4.9, 0.4], [6.0, 1.0], [0.3, -0.1]])
    batch = bm.backbones(pulls[:, 0], pulls[:, 1])
    for k, (a_x, a_y) in enumerate(pulls):
        np.testing.assert_allclose(batch[k], reference(a_x, a_y), atol=1e-15)
    np.testing.assert_allclose(bm.jacobians(pulls[:, 0], pulls[:, 1])[1], bm.jacobian(1.3, -2.2), atol=1e-15)


def test_the_solve_log_stays_bounded(monkeypatch):
    import tdcr.ctrl.mpc as mpc_module

    monkeypatch.setattr(mpc_module, "SOLVE_HISTORY", 3)
    mpc = HeightMPC(CFG, target_m=0.040, height_map=MAP)
    for _ in range(10):
        mpc.command(0.01, 1.0)
    assert len(mpc.solve_ms) == 3 and mpc.stats["solves"] == 10
