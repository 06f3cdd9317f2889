"""The sensor-bus master on a pseudo-terminal: a simulated robot's measurements, on the firmware's timing.

:class:`SensorStreamEmulator` takes records from a pluggable source (a ``queue.Queue`` or a
callable ``next_records() -> list[Record]``), encodes them as the ESP32-S3 master would
(:mod:`tdcr.plants.hardware.sensor_bus`) and writes each packet when the wall clock reaches its
master stamp: ``t0 + (stamp - first stamp) / speed``. It adds what the master adds on its own:
coil events (inferred from the rounds unless the source gives them) and a heartbeat; and it
injects faults: byte corruption, dropped packets, and the line closing mid-stream.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from typing import Callable, Sequence, Union

import numpy as np

from tdcr.plants.hardware.emulators.pty import PseudoTerminal
from tdcr.plants.hardware.sensor_bus import CoilEvent, MasterStatus, SensorBusEncoder
from tdcr.plants.measurements import NO_COIL, AttitudeFrame, MagRound, Record

Source = Union["queue.Queue", Callable[[], Sequence[Record] | None]]

#: how long a write into a full line is retried before the rest of the packet is dropped (an overrun)
WRITE_RETRY_S = 0.05


class SensorStreamEmulator:
    """Stream records over a pty as the bus master would.

    Parameters
    ----------
    records_source : a ``queue.Queue`` whose items are records or lists of records (``None``: end of
        stream), or a callable ``next_records()`` returning the records that follow (an empty list:
        none yet, ask again; ``None``: end of stream). ``SpoolState`` and ``GroundTruth`` are
        skipped (they do not travel on this bus); ``CoilEvent`` is sent as given.
    pty : the line to write on (a new :class:`PseudoTerminal` by default; :attr:`port` is its path)
    speed : wall-clock speed-up (2: packets come twice as fast as the master would send them)
    corrupt_probability : probability of each byte on the wire being replaced by another value
    drop_probability : probability of each packet not being sent (its sequence number still used)
    seed : seeds the fault injection
    heartbeat_s : master time between status packets (``None``: none)
    infer_coil_events : derive coil on/off events from the rounds when the source gives none
        (on: stamped at the burst's first round; off: at the next attitude block; both bounds of
        the true switch, which precedes them)
    first_seq, stamp_offset_us : the master's first sequence number and clock offset (to test wraps)
    start : start the streaming thread now (else call :meth:`start`)

    Attributes
    ----------
    port : the client's device path
    sent_packets, dropped_packets, corrupted_bytes, late_packets, overrun_bytes : what was done
    error : the exception that stopped the source, if any
    """

    def __init__(self, records_source: Source, *, pty: PseudoTerminal | None = None, speed: float = 1.0,
                 corrupt_probability: float = 0.0, drop_probability: float = 0.0, seed: int = 0,
                 heartbeat_s: float | None = 1.0, infer_coil_events: bool = True, first_seq: int = 0,
                 stamp_offset_us: int = 0, start: bool = True) -> None:
        if not (np.isfinite(speed) and speed > 0):
            raise ValueError(f"sensor stream emulator: expected a positive speed, got {speed!r}")
        for name, p in (("corrupt_probability", corrupt_probability), ("drop_probability", drop_probability)):
            if not (0.0 <= p <= 1.0):
                raise ValueError(f"sensor stream emulator: expected {name} in [0, 1], got {p!r}")
        if heartbeat_s is not None and not (np.isfinite(heartbeat_s) and heartbeat_s > 0):
            raise ValueError(f"sensor stream emulator: expected a positive heartbeat_s in s or None, got {heartbeat_s!r}")
        if not (isinstance(records_source, queue.Queue) or callable(records_source)):
            raise TypeError(f"sensor stream emulator: expected a queue.Queue or a callable next_records(), got "
                            f"{type(records_source).__name__}")
        self.source = records_source
        self.pty = pty or PseudoTerminal()
        self.port = self.pty.port
        self.speed = float(speed)
        self.corrupt_probability = float(corrupt_probability)
        self.drop_probability = float(drop_probability)
        self.rng = np.random.default_rng(seed)
        self.heartbeat_s = heartbeat_s
        self.infer_coil_events = infer_coil_events
        self.encoder = SensorBusEncoder(first_seq, stamp_offset_us)
        self.sent_packets = self.dropped_packets = self.corrupted_bytes = 0
        self.late_packets = self.overrun_bytes = 0
        self.error: BaseException | None = None
        self._coil_on = NO_COIL
        self._source_has_coil_events = False
        self._next_heartbeat_s: float | None = None
        self._sweeps = self._rounds = 0
        self._n_boards = 0
        self._pending: deque[tuple[float, bytes]] = deque()
        self._t0: float | None = None
        self._first_stamp_s = 0.0
        self._stop = threading.Event()
        self._ended = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sensor-stream-emulator", daemon=True)
        if start:
            self.start()

    # --- life cycle -----------------------------------------------------------------------------
    def start(self) -> None:
        self._thread.start()

    @property
    def finished(self) -> bool:
        """The source ended (or failed) and everything it gave was written."""
        return self._ended.is_set()

    @property
    def master_time_s(self) -> float | None:
        """The master time the wall clock has reached now, ``first stamp + (now - t0) * speed`` (s), for a
        driver that advances its simulation in real time; ``None`` before the first packet went out."""
        if self._t0 is None:
            return None
        return self._first_stamp_s + (time.monotonic() - self._t0) * self.speed

    def wait(self, timeout_s: float | None = None) -> bool:
        """Wait for :attr:`finished`; returns it."""
        return self._ended.wait(timeout_s)

    def stop(self) -> None:
        """Stop streaming; the line stays open (the master hangs, silent)."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)

    def close(self) -> None:
        """Unplug mid-stream: stop the thread (it wakes at once from its wait) and close the line (the
        client's next read fails). The thread stops first so that it never writes to a descriptor
        number that the closing freed for reuse."""
        self.stop()
        self.pty.close()

    def __enter__(self) -> "SensorStreamEmulator":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- the stream -----------------------------------------------------------------------------
    def _fetch(self) -> list | None:
        """The next records from the source ([] none yet, None at the end)."""
        if isinstance(self.source, queue.Queue):
            try:
                item = self.source.get(timeout=0.02)
            except queue.Empty:
                return []
            if item is None:
                return None
            return list(item) if isinstance(item, (list, tuple)) else [item]
        got = self.source()
        if got is None:
            return None
        got = list(got)
        if not got:
            time.sleep(0.002)
        return got

    def _with_master_packets(self, records: list) -> list:
        """Insert what the master sends on its own: coil events and heartbeats."""
        out: list = []
        for r in records:
            if isinstance(r, CoilEvent):
                self._source_has_coil_events = True
            if not isinstance(r, (AttitudeFrame, MagRound, CoilEvent, MasterStatus)):
                continue
            t = float(r.board_t_s[0]) if isinstance(r, AttitudeFrame) else float(r.t_s)
            if self.heartbeat_s is not None:
                if self._next_heartbeat_s is None:
                    self._next_heartbeat_s = t
                if t >= self._next_heartbeat_s:
                    out.append(MasterStatus(t, self._n_boards, int(self._coil_on != NO_COIL), self._sweeps,
                                            self._rounds, 0, self.dropped_packets))
                    self._next_heartbeat_s = t + self.heartbeat_s
            if self.infer_coil_events and not self._source_has_coil_events:
                if isinstance(r, MagRound) and r.coil != self._coil_on:
                    if self._coil_on != NO_COIL:
                        out.append(CoilEvent(t, self._coil_on, False))
                    if r.coil != NO_COIL:
                        out.append(CoilEvent(t, r.coil, True))
                    self._coil_on = r.coil
                elif isinstance(r, AttitudeFrame) and self._coil_on != NO_COIL:
                    out.append(CoilEvent(t, self._coil_on, False))
                    self._coil_on = NO_COIL
            if isinstance(r, AttitudeFrame):
                self._sweeps += 1
                self._n_boards = r.n_boards
            elif isinstance(r, MagRound):
                self._rounds += 1
            out.append(r)
        return out

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                if not self._pending:
                    got = self._fetch()
                    if got is None:
                        return
                    self._pending.extend(self.encoder.frames(self._with_master_packets(got)))
                    continue
                stamp_s, frame = self._pending[0]
                if self._t0 is None:
                    self._t0, self._first_stamp_s = time.monotonic(), stamp_s
                due = self._t0 + (stamp_s - self._first_stamp_s) / self.speed
                wait = due - time.monotonic()
                if wait > 0:
                    if self._stop.wait(wait):
                        return
                elif wait < -0.05:
                    self.late_packets += 1
                self._pending.popleft()
                self._send(frame)
        except BaseException as e:  # noqa: BLE001 (reported through .error; the thread must not die silently)
            self.error = e
        finally:
            self._ended.set()

    def _send(self, frame: bytes) -> None:
        if self.drop_probability and self.rng.random() < self.drop_probability:
            self.dropped_packets += 1
            return
        if self.corrupt_probability:
            hit = self.rng.random(len(frame)) < self.corrupt_probability
            if hit.any():
                b = np.frombuffer(frame, dtype=np.uint8).copy()
                b[hit] ^= self.rng.integers(1, 256, int(hit.sum()), dtype=np.uint8)
                frame = b.tobytes()
                self.corrupted_bytes += int(hit.sum())
        self.sent_packets += 1
        deadline = time.monotonic() + WRITE_RETRY_S
        while frame and not self.pty.closed:
            n = self.pty.write(frame)
            frame = frame[n:]
            if frame:
                if time.monotonic() > deadline or self._stop.is_set():
                    self.overrun_bytes += len(frame)
                    return
                time.sleep(0.001)
