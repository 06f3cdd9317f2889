"""The acquisition schedule against the paper's figures (subsection Acquisition)."""

import itertools

import numpy as np
import pytest

from tdcr.plants.measurements import AttitudeFrame, MagRound
from tdcr.plants.robot import BusConfig
from tdcr.plants.sim import schedule
from tdcr.plants.sim.plant import SimPlant


def take_until(bus, n_boards, t_end_s):
    tick = bus.clock_resolution_s
    return list(itertools.takewhile(lambda e: e.tick * tick <= t_end_s, schedule.events(bus, n_boards)))


def frame_times(events, tick):
    return np.array([e.tick * tick for e in events if isinstance(e, schedule.BlockRead) and e.last_in_sweep])


def correction_times(events, tick, coil):
    return np.array([e.tick * tick for e in events if isinstance(e, schedule.CoilSwitch) and e.on and e.coil == coil])


def test_nine_modules_give_16_7_hz_and_a_correction_every_n_t_pair():
    bus, n = BusConfig(), 10
    ev = take_until(bus, n, 60.0)
    frames = frame_times(ev, bus.clock_resolution_s)
    rate = (len(frames) - 1) / (frames[-1] - frames[0])
    assert rate == pytest.approx(16.7, abs=0.5)
    assert rate == pytest.approx(schedule.nominal_frame_rate_hz(bus, n), rel=1e-3)
    sweep = 10 * (bus.block_s + bus.block_gap_s)
    assert sweep == pytest.approx(0.052)  # the paper's ten-board sweep
    for joint in range(1, 10):  # joint j is corrected by the burst of coil j - 1
        period = np.diff(correction_times(ev, bus.clock_resolution_s, joint - 1))
        np.testing.assert_allclose(period, 9 * bus.pair_period_s, atol=1e-9)  # N T_pair = 2.7 s ~ 3 s


def test_eight_modules_run_faster_as_in_the_height_hold_demo():
    bus, n = BusConfig(), 9
    ev = take_until(bus, n, 60.0)
    frames = frame_times(ev, bus.clock_resolution_s)
    rate = (len(frames) - 1) / (frames[-1] - frames[0])
    # a sweep in progress finishes before the next burst: 6 sweeps of 46.8 ms + 40 ms per pair
    pair = 0.040 + 6 * 9 * 0.0052
    assert rate == pytest.approx(6 / pair, rel=1e-3)
    assert rate == pytest.approx(18.6, abs=0.3)  # the paper measured 18.6 Hz with 8 modules
    period = np.diff(correction_times(ev, bus.clock_resolution_s, 0))
    np.testing.assert_allclose(period, 8 * pair, atol=1e-9)


def test_bursts_round_robin_and_poll_only_the_other_boards():
    bus, n = BusConfig(), 10
    ev = take_until(bus, n, 6.0)
    ons = [e for e in ev if isinstance(e, schedule.CoilSwitch) and e.on]
    assert [e.coil for e in ons[:18]] == list(range(9)) * 2  # the tip board's coil never fires
    for on, off in zip(ons, [e for e in ev if isinstance(e, schedule.CoilSwitch) and not e.on]):
        assert (off.tick - on.tick) * bus.clock_resolution_s == pytest.approx(bus.coil_on_s)
        polls = [e for e in ev if isinstance(e, schedule.MagPoll) and on.tick < e.tick <= off.tick]
        assert len(polls) == 13 and all(p.coil == on.coil for p in polls)  # 40 ms / ~3 ms rounds
        blocks = [e for e in ev if isinstance(e, schedule.BlockRead) and on.tick < e.tick < off.tick]
        assert not blocks  # attitude polling pauses during the burst


def test_plant_records_carry_master_clock_stamps(config):
    plant = SimPlant(config, seed=2)
    recs = plant.run_until(3.0)
    t = np.array([r.t_s for r in recs])
    assert np.all(np.diff(t) >= 0)
    np.testing.assert_allclose(t * 1e6, np.round(t * 1e6), atol=1e-6)  # whole microseconds
    rounds = [r for r in recs if isinstance(r, MagRound)]
    for r in rounds:
        assert r.coil not in r.boards and len(r.boards) == config.n_boards - 1
    frames = [r for r in recs if isinstance(r, AttitudeFrame)]
    for f in frames:
        assert np.all(np.diff(f.board_t_s) == pytest.approx(config.bus.block_s + config.bus.block_gap_s))
        assert f.t_s == f.board_t_s[-1]


@pytest.mark.parametrize("n_modules", [1, 64])
def test_the_smallest_and_largest_robots_stream(config, n_modules):
    cfg = config.with_modules(n_modules)
    plant = SimPlant(cfg, seed=0)
    plant.set_torque_enabled([True, False, False, False])
    plant.command([1.0, 0.0, 0.0, 0.0])
    recs = plant.run_until(3.0)
    frames = [r for r in recs if isinstance(r, AttitudeFrame)]
    assert frames and all(f.n_boards == n_modules + 1 for f in frames)
    rate = schedule.nominal_frame_rate_hz(cfg.bus, cfg.n_boards)
    assert abs(len(frames) - rate * 3.0) <= max(1.0, 0.05 * rate * 3.0)  # up to a burst's worth at the edges
    rounds = [r for r in recs if isinstance(r, MagRound)]
    assert rounds and all(len(r.boards) == n_modules for r in rounds)
    assert np.all(np.isfinite(plant.data.qpos))
