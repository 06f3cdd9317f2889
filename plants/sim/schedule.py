"""The firmware's acquisition schedule (paper, subsection Acquisition).

The master loops: when ``T_pair`` has passed since the last burst it fires
the next coil (round robin over the coils 0..N-1, each read by the board
below it) for ``coil_on_s`` while polling only the other boards' 12-byte
magnetometer blocks back to back; otherwise it sweeps the 96-byte attitude
blocks of all N + 1 boards. A sweep in progress finishes before a burst, so
the frame rate is (1 - coil_on/T_pair) / sweep for N = 9 (16.7 Hz) and a
little above that for N = 8 (18.7 Hz; the paper measured 18.6 Hz).

Times are integer ticks of the master clock (``bus.clock_resolution_s``), so
that a stamp survives any round trip exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

from tdcr.plants.robot import BusConfig


class ScheduleError(ValueError):
    """A bus schedule that cannot advance to the next attitude frame."""


#: the most bus events between two attitude frames before a schedule counts as stuck (a burst holds
#: coil_on / round rounds, a sweep n_boards blocks: a few hundred at most)
MAX_EVENTS_PER_FRAME = 100_000


@dataclass(frozen=True)
class BlockRead:
    """A board's 96-byte attitude block finished at ``tick``."""

    tick: int
    board: int
    last_in_sweep: bool


@dataclass(frozen=True)
class CoilSwitch:
    """Coil ``coil`` switched on (``on``) or off at ``tick``."""

    tick: int
    coil: int
    on: bool


@dataclass(frozen=True)
class MagPoll:
    """One round of magnetometer blocks of every board but the coil's, ended at ``tick``."""

    tick: int
    coil: int


Event = BlockRead | CoilSwitch | MagPoll


@dataclass(frozen=True)
class Timing:
    """The schedule's durations in clock ticks."""

    tick_s: float
    block: int
    gap: int
    pair: int
    coil_on: int
    round: int

    @classmethod
    def from_bus(cls, bus: BusConfig, n_boards: int) -> "Timing":
        to = lambda s: max(1, int(round(s / bus.clock_resolution_s)))  # noqa: E731
        return cls(bus.clock_resolution_s, to(bus.block_s), int(round(bus.block_gap_s / bus.clock_resolution_s)),
                   to(bus.pair_period_s), to(bus.coil_on_s), to(bus.mag_block_s * (n_boards - 1)))

    def sweep_ticks(self, n_boards: int) -> int:
        return n_boards * (self.block + self.gap)


def events(bus: BusConfig, n_boards: int) -> Iterator[Event]:
    """The endless event stream of the bus master, in time order, from tick 0.

    Parameters
    ----------
    bus : timing parameters
    n_boards : N + 1; coils 0..N-1 fire in turn (the tip board's coil has no reader)
    """
    tm = Timing.from_bus(bus, n_boards)
    n_coils = n_boards - 1
    if n_coils > 0 and tm.coil_on >= tm.pair:
        raise ScheduleError(f"bus schedule: expected coil_on_s ({bus.coil_on_s} s) shorter than pair_period_s "
                            f"({bus.pair_period_s} s) in clock ticks of {bus.clock_resolution_s} s, got "
                            f"{tm.coil_on} >= {tm.pair} ticks: the master would never leave the burst")
    t = 0
    next_pair = 0
    coil = 0
    while True:
        if n_coils > 0 and t >= next_pair:
            t_on = t
            yield CoilSwitch(t, coil, True)
            while t + tm.round <= t_on + tm.coil_on:
                t += tm.round
                yield MagPoll(t, coil)
            t = t_on + tm.coil_on
            yield CoilSwitch(t, coil, False)
            next_pair = t_on + tm.pair
            coil = (coil + 1) % n_coils
        else:
            for b in range(n_boards):
                t += tm.block
                yield BlockRead(t, b, b == n_boards - 1)
                t += tm.gap


def nominal_frame_rate_hz(bus: BusConfig, n_boards: int) -> float:
    """Frames per second of the schedule above, from its period (for checks and docs)."""
    tm = Timing.from_bus(bus, n_boards)
    sweep = tm.sweep_ticks(n_boards)
    free = tm.pair - tm.coil_on
    sweeps = max(1, -(-free // sweep))  # ceil: a sweep in progress finishes
    period = tm.coil_on + sweeps * sweep
    return sweeps / (period * tm.tick_s) if n_boards > 1 else 1.0 / (sweep * tm.tick_s)
