"""A pseudo-terminal pair: the device's end for an emulator, a port path for the client.

The client (dynamixel-sdk, pyserial) opens :attr:`PseudoTerminal.port` as it would open
``/dev/ttyUSB0``; the emulator reads and writes the master end. The emulator keeps the slave end
open too, so that a client opening and closing the port never hangs the line up; :meth:`close`
closes both, which the client sees as the device unplugged.
"""

from __future__ import annotations

import os
import select
import termios
import tty


#: termios speed codes -> bit/s
_SPEEDS = {getattr(termios, name): int(name[1:]) for name in dir(termios) if name[0] == "B" and name[1:].isdigit()}


class PseudoTerminal:
    """One pty pair in raw mode (no echo, no line discipline), its master end non-blocking.

    Attributes
    ----------
    port : the slave's path, for the client
    master_fd : the emulator's end
    """

    def __init__(self) -> None:
        self.master_fd, self._slave_fd = os.openpty()
        tty.setraw(self._slave_fd, termios.TCSANOW)
        self.port = os.ttyname(self._slave_fd)
        os.set_blocking(self.master_fd, False)
        self.closed = False

    def read(self, timeout_s: float) -> bytes:
        """What the client wrote, waiting up to ``timeout_s`` for the first byte (b"" when none came)."""
        if self.closed:
            return b""
        ready, _, _ = select.select([self.master_fd], [], [], timeout_s)
        if not ready:
            return b""
        try:
            return os.read(self.master_fd, 65536)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:  # the line went away under us
            return b""

    def write(self, data: bytes) -> int:
        """Send ``data`` to the client as far as the line takes it now; returns the bytes written (a full
        line drops the rest, as a UART whose host does not read overruns)."""
        if self.closed:
            return 0
        try:
            return os.write(self.master_fd, data)
        except (BlockingIOError, InterruptedError):
            return 0
        except OSError:
            return 0

    def line_baud(self) -> int | None:
        """The bit rate the client set on the line (a pty carries no bits, but it keeps the client's setting), or
        None once closed."""
        if self.closed:
            return None
        try:
            return _SPEEDS.get(termios.tcgetattr(self.master_fd)[5])
        except termios.error:
            return None

    def close(self) -> None:
        """Unplug: close both ends (the client's next read fails)."""
        if self.closed:
            return
        self.closed = True
        for fd in (self.master_fd, self._slave_fd):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self) -> "PseudoTerminal":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
