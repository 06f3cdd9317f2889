"""The Gymnasium environment: the env checker on both ids, vector envs, no truth in observations, safety."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import tdcr.ctrl  # noqa: F401  (registers the ids)
from tdcr.ctrl.env import TendonRobotEnv, arc_backbone, height_reward, shape_reward


@pytest.mark.parametrize("env_id", ["tdcr/HeightHold-v0", "tdcr/ShapeHold-v0"])
def test_env_checker_passes(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    env.close()


def test_observation_is_the_observer_output_and_truth_stays_in_info():
    env = gym.make("tdcr/HeightHold-v0")
    obs, info = env.reset(seed=3)
    assert set(obs) == {"backbone_m", "directions", "tip_height_m", "spool_rad", "time_s", "target_height_m"}
    assert {"true_tip_height_m", "true_backbone_m", "true_tendon_tension_N", "tendon_tension_N"} <= set(info)
    # hanging straight after the settle: estimate and truth agree, the spool sits at its reference
    assert abs(obs["tip_height_m"][0] - info["true_tip_height_m"]) < 0.003
    np.testing.assert_allclose(obs["spool_rad"], 0.0, atol=0.05)
    # pulling the active tendon raises the tip, and the reward follows the height error
    for _ in range(30):
        obs, reward, terminated, truncated, info = env.step(np.array([2.0, 0.0, 0.0, 0.0], dtype=np.float32))
    assert obs["tip_height_m"][0] > 0.005 and not terminated
    assert reward == pytest.approx(float(height_reward(obs["tip_height_m"][0], 0.040)), abs=1e-4)
    # the same seed gives the same episode
    a, _ = env.reset(seed=3)
    b, _ = env.reset(seed=3)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    env.close()


def test_rewards_are_pure_functions_of_achieved_and_desired():
    assert height_reward(0.03, 0.04) == pytest.approx(-1.0)
    np.testing.assert_allclose(height_reward(np.array([0.04, 0.05]), 0.04), [0.0, -1.0])
    from tdcr.plants.robot import RobotConfig

    cfg = RobotConfig()
    target = arc_backbone(cfg, np.radians(5.0), 0.0)
    assert shape_reward(target, target) == 0.0
    shifted = target + np.array([0.0, 0.01, 0.0])
    assert shape_reward(shifted, target) == pytest.approx(-1.0)
    # a constant-curvature target: every joint turned by the same angle, in its plane
    u = np.diff(target, axis=0)
    cosines = np.sum(u[1:] * u[:-1], axis=1) / cfg.pivot_spacing_m**2
    np.testing.assert_allclose(cosines, np.cos(np.radians(5.0)))
    np.testing.assert_allclose(target[:, 1], 0.0, atol=1e-15)


def test_over_tension_terminates_with_its_reason_stops_the_spools_and_needs_a_reset():
    from gymnasium.error import ResetNeeded

    env = TendonRobotEnv("height", n_modules=4, active_tendons=(0,), max_tension_N=5.0, observer="quaternion")
    env.reset(seed=0)
    for _ in range(200):
        _, _, terminated, _, info = env.step(np.array([3.0, 0, 0, 0], dtype=np.float32))
        if terminated:
            break
    assert terminated and "tension" in info["terminated_because"] and "Present Current" in info["terminated_because"]
    # measured, and in time: the physics was over the limit too, and not for more than a few frames unflagged
    assert np.max(info["true_tendon_tension_N"]) > 4.0 and np.max(info["tendon_tension_N"]) > 5.0
    assert info["true_over_tension_unflagged_s"] < 0.25
    assert np.all(env.plant.spools.goal_velocity_rad_s == 0.0)   # commanded to zero at termination
    with pytest.raises(ResetNeeded, match="expected reset"):
        env.step(np.array([3.0, 0, 0, 0], dtype=np.float32))
    assert np.all(env.plant.spools.goal_velocity_rad_s == 0.0)   # and the refused step sent nothing
    env.reset(seed=1)
    env.step(np.array([1.0, 0, 0, 0], dtype=np.float32))
    assert env.plant.spools.goal_velocity_rad_s[0] == pytest.approx(1.0)
    # hanging with the tendon slack, the current's noise (~1 N of tension per reading) never trips the limit
    for _ in range(150):
        _, _, terminated, _, _ = env.step(np.zeros(4, dtype=np.float32))
        assert not terminated


@pytest.mark.parametrize("kwargs, match", [
    ({"max_tension_N": float("nan")}, "max_tension_N: expected a finite number"),
    ({"max_tension_N": -1.0}, "max_tension_N: expected a finite number"),
    ({"target_height_m": float("nan")}, "target_height_m: expected a finite number"),
    ({"target_height_m": -0.01}, "target_height_m: expected a finite number"),
    ({"settle_s": -1.0}, "settle_s: expected a finite number"),
    ({"settle_s": float("nan")}, "settle_s: expected a finite number"),
    ({"limit_hold_s": float("inf")}, "limit_hold_s: expected a finite number"),
    ({"robot": -1}, "robot: expected an integer seed"),
])
def test_numbers_that_would_switch_a_check_off_or_leave_the_space_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TendonRobotEnv("height", n_modules=2, observer="quaternion", **kwargs)


def test_a_reset_target_outside_the_space_is_refused():
    env = TendonRobotEnv("height", n_modules=2, observer="quaternion")
    for bad in (float("nan"), -0.01, 1.0):
        with pytest.raises(ValueError, match="target_height_m: expected a finite number"):
            env.reset(seed=0, options={"target_height_m": bad})


def test_bad_arguments_and_actions_are_rejected():
    with pytest.raises(ValueError, match="expected task one of height, shape"):
        TendonRobotEnv("reach")
    with pytest.raises(ValueError, match="expected active tendons among 0..3"):
        TendonRobotEnv(active_tendons=(5,))
    with pytest.raises(ValueError, match="expected plant one of sim, hardware or a plant object, got 'robot'"):
        TendonRobotEnv(plant="robot", observer="quaternion", n_modules=2)
    with pytest.raises(ValueError, match=r"plant 'hardware' expects the robot TOML's \[hardware\] servo_port and "
                                         "sensor_port, got none"):
        TendonRobotEnv(plant="hardware", observer="quaternion", n_modules=2)
    with pytest.raises(ValueError, match="the fused observer expects a joint model and a calibration"):
        TendonRobotEnv(n_modules=2)  # built directly: the files are not made behind the caller's back
    env = TendonRobotEnv(n_modules=2, observer="quaternion")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"expected a finite action of shape \(4,\)"):
        env.step(np.zeros(3))


@pytest.mark.parametrize("vector_cls", [gym.vector.SyncVectorEnv, gym.vector.AsyncVectorEnv])
def test_vector_envs_step_in_lockstep(vector_cls):
    envs = vector_cls([lambda: gym.make("tdcr/HeightHold-v0") for _ in range(2)])
    obs, info = envs.reset(seed=[1, 2])
    assert obs["backbone_m"].shape == (2, 9, 3)
    for _ in range(5):
        obs, reward, terminated, truncated, info = envs.step(np.tile([1.0, 0, 0, 0], (2, 1)).astype(np.float32))
    assert reward.shape == (2,) and obs["tip_height_m"].shape == (2, 1)
    assert not np.any(terminated)
    envs.close()


def test_shape_reward_compares_the_observed_backbone_with_its_target():
    """Both in the robot's base frame: the reward is the pure function of what the observation shows."""
    env = gym.make("tdcr/ShapeHold-v0", observer="quaternion")
    obs, _ = env.reset(seed=2)
    for _ in range(30):   # bend toward tendon 0 (its antagonist paying out), so that the frame matters
        obs, reward, *_ = env.step(np.array([2.0, 0.0, -2.0, 0.0], dtype=np.float32))
    assert obs["backbone_m"][-1, 0] > 0.02                    # toward +x, tendon 0's side, in the base frame
    assert reward == pytest.approx(shape_reward(obs["backbone_m"], obs["target_backbone_m"]), abs=1e-3)
    env.close()


def test_steps_need_a_reset_and_finite_actions_and_the_arguments_are_what_they_say():
    from gymnasium.error import ResetNeeded

    env = TendonRobotEnv(n_modules=2, observer="quaternion")
    with pytest.raises(ResetNeeded, match="expected reset"):
        env.step(np.zeros(4))
    env.reset(seed=0)
    for bad in (np.array([np.nan, 0, 0, 0]), np.array([np.inf, 0, 0, 0])):
        with pytest.raises(ValueError, match="expected a finite action"):
            env.step(bad)
    with pytest.raises(ValueError, match="expected reset options among target_height_m, got target"):
        env.reset(seed=0, options={"target": 0.03})
    for tendons in ((0.7,), (True,), (4,)):
        with pytest.raises(ValueError, match="expected active tendons among 0..3"):
            TendonRobotEnv(n_modules=2, observer="quaternion", active_tendons=tendons)
    with pytest.raises(ValueError, match="compensate_compression: expected True or False"):
        TendonRobotEnv(n_modules=2, observer="quaternion", compensate_compression="no")
    with pytest.raises(ValueError, match="expected plant one of sim, hardware"):
        TendonRobotEnv(n_modules=2, observer="quaternion", plant="hw")  # at once, not at the first reset


def test_a_plant_that_is_not_one_is_refused_when_the_env_is_made():
    for plant in (None, 42, b"sim"):
        with pytest.raises(ValueError, match="expected plant 'sim' or a plant object"):
            TendonRobotEnv(n_modules=2, observer="quaternion", plant=plant)
    env = TendonRobotEnv(n_modules=2, observer="quaternion")
    for options in (5, "target_height_m"):
        with pytest.raises(ValueError, match="expected reset options as a dict"):
            env.reset(seed=0, options=options)
    with pytest.raises(ValueError, match="as a sequence"):
        TendonRobotEnv(n_modules=2, observer="quaternion", active_tendons=5)


def test_an_unreadable_current_fails_closed():
    """One NaN Present Current would switch the tension limit off (NaN > limit is never true): it is a plant fault,
    the episode ends and the spools are commanded to zero."""
    from tdcr.plants.measurements import SpoolState

    env = TendonRobotEnv("height", n_modules=2, active_tendons=(0,), observer="quaternion")
    env.reset(seed=0)
    plant = env.plant
    real_next = plant.next_frame

    def with_a_nan():
        out = []
        for r in real_next():
            if isinstance(r, SpoolState):
                c = np.array(r.current_A)
                c[1] = np.nan
                r = SpoolState(r.t_s, r.position_rad, r.velocity_rad_s, r.goal_velocity_rad_s, r.torque_enabled, c)
            out.append(r)
        return out

    plant.next_frame = with_a_nan
    _, _, terminated, _, info = env.step(np.array([1.0, 0, 0, 0], dtype=np.float32))
    assert terminated and "non-finite Present Current" in info["terminated_because"]
    assert np.all(env.plant.spools.goal_velocity_rad_s == 0.0)


def test_the_default_tension_limit_fires_before_the_servo_stalls():
    """Wound until the servo's current limit (its stall at 30 N of tendon), the default limit (90 % of it) ends the
    episode on the measured tension; the height hold's load (~21 N) stays below it (tests/experiments)."""
    env = TendonRobotEnv("height", n_modules=4, active_tendons=(0,), observer="quaternion")
    assert env.max_tension_N == pytest.approx(0.9 * env.config.spool.stall_tension_N)
    env.reset(seed=0)
    for _ in range(600):
        _, _, terminated, _, info = env.step(np.array([3.0, 0, 0, 0], dtype=np.float32))
        if terminated:
            break
    assert terminated and f"over {env.max_tension_N} N" in info["terminated_because"], info.get("terminated_because")

