"""Consistent Overhead Byte Stuffing (COBS), with the zero byte as the frame delimiter.

COBS rewrites a packet so that it holds no zero byte; a zero then marks the end of a frame
on the wire and a receiver resynchronizes at the next zero after any corruption. The
encoding splits the packet at its zeros into runs; each run is sent as one code byte
(its length + 1, at most 0xFF) followed by its non-zero bytes. A code of 0xFF means a run
of 254 non-zero bytes *not* followed by a zero. The overhead is one byte, plus one per
254 bytes of data.

The functions here do not add or strip the 0x00 delimiter: the caller frames.
"""

from __future__ import annotations


class COBSDecodeError(ValueError):
    """A frame that is not a valid COBS encoding."""


def max_encoded_length(n: int) -> int:
    """The longest COBS encoding of ``n`` bytes (without the delimiter): ``n + n // 254 + 1``."""
    if n < 0:
        raise ValueError(f"COBS length: expected a non-negative byte count, got {n!r}")
    return n + n // 254 + 1


def encode(data: bytes) -> bytes:
    """COBS-encode ``data``; the result holds no zero byte.

    Parameters
    ----------
    data : any bytes (zeros included)

    Returns
    -------
    bytes of length ``len(data) + 1`` up to :func:`max_encoded_length`
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise TypeError(f"COBS encode: expected bytes, got {type(data).__name__}")
    data = bytes(data)
    out = bytearray()
    code_at = 0          # where the current run's code byte sits
    out.append(0)        # placeholder for it
    run = 0
    for byte in data:
        if byte == 0:
            out[code_at] = run + 1
            code_at = len(out)
            out.append(0)
            run = 0
            continue
        out.append(byte)
        run += 1
        if run == 254:
            out[code_at] = 0xFF
            code_at = len(out)
            out.append(0)
            run = 0
    out[code_at] = run + 1
    return bytes(out)


def decode(frame: bytes) -> bytes:
    """Invert :func:`encode`.

    Parameters
    ----------
    frame : one encoded frame, without its 0x00 delimiter

    Raises
    ------
    COBSDecodeError
        on an empty frame, a zero byte inside the frame, or a code byte that points past
        the frame's end.
    """
    if not isinstance(frame, (bytes, bytearray, memoryview)):
        raise TypeError(f"COBS decode: expected bytes, got {type(frame).__name__}")
    frame = bytes(frame)
    n = len(frame)
    if n == 0:
        raise COBSDecodeError("COBS decode: expected a frame of at least one byte, got an empty frame")
    zero = frame.find(0)
    if zero >= 0:
        raise COBSDecodeError(f"COBS decode: expected no zero byte inside a frame, got one at offset {zero} of {n}")
    out = bytearray()
    i = 0
    while i < n:
        code = frame[i]
        end = i + code
        if end > n:
            raise COBSDecodeError(f"COBS decode: expected the code byte at offset {i} ({code}) to end within the "
                                  f"frame of {n} bytes, got a run ending at {end}")
        out += frame[i + 1:end]
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)
