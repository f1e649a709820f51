"""The binary column batch: the telemetry wire contract's samples as packed little-endian arrays.

A fleet's worker spends a third of its core on parsing JSON text (``benchmarks.speed_targets``);
this layout carries the same samples as the JSON column batch, value for value, in arrays that
numpy reads without parsing. Layout (all little-endian)::

    offset  size  field
    0       4     magic b"\\x89HTB" (0x89 never starts UTF-8 text, so never a JSON payload)
    4       1     version, 1
    5       1     flags: bit 0 set = a fault column follows the sensors; other bits 0
    6       2     reserved, 0
    8       4     n, uint32: samples in the batch (1 <= n <= the decoder's max_batch)
    12      4     reserved, 0
    16      8n    seq, uint64
    16+8n   8n    t, float64: sender time, s
    16+16n  72n   the sensors, float64 at the edge unit (bar, mm, L/min, %, C, rpm, N m), one
                  column of n per sensor in ``telemetry.FIELDS`` order; NaN = dropout
    16+88n  2n    fault, uint16: the sender's fault bits (only where flags bit 0 is set)

The values mean what the JSON contract's do (``telemetry``'s docstring): NaN is JSON's null, a
sensor value outside ``SENSOR_RANGES`` (infinities included) is a flagged dropout. Per sample:
a NaN ``t`` is ``missing_t``, a ``t`` past 1e12 s (or infinite) ``bad_t``, a fault word over the
sensor bits ``bad_fault``; such a sample is dropped alone. A payload that starts with the magic
but whose header or size is wrong is rejected whole: ``bad_header`` (version, flags or reserved
bytes), ``wrong_size`` (its length is not the one its header gives), ``empty_batch`` (n = 0),
``batch_too_long``. A seq of 2**63 or more is taken modulo 2**63, as ``twin.sample.seq_array``
does for JSON.

The encoder rounds to each field's resolution exactly as the JSON encoders do, so a bench run
sent in this layout decodes to the same samples as in the JSON ones (``tests/test_binary_batch``).
"""

from __future__ import annotations

import struct

import numpy as np

MAGIC = b"\x89HTB"
VERSION = 1
HEADER = struct.Struct("<4sBBHII")  # magic, version, flags, reserved, n, reserved
HEADER_BYTES = HEADER.size
FLAG_FAULT = 1
N_SENSORS = 9  # len(telemetry.FIELDS); checked there
BYTES_PER_SAMPLE = 8 + 8 + 8 * N_SENSORS  # seq, t, sensors (a fault column adds 2)
_SEQ_MASK = np.int64(2**63 - 1)


def is_binary(payload) -> bool:
    """Whether ``payload`` claims this layout (its first four bytes are the magic)."""
    return not isinstance(payload, str) and bytes(payload[:4]) == MAGIC


def pack(seq, t_s, edge: np.ndarray, fault) -> bytes:
    """One binary batch: ``seq`` (n ints >= 0), ``t_s`` (n, s), ``edge`` [n, sensors] at the
    edge units (already rounded; NaN = dropout), ``fault`` (n bit words; a column only where
    some word is not 0)."""
    seq = np.asarray(seq, dtype=np.uint64)
    n = len(seq)
    fault = np.asarray(fault, dtype=np.int64)
    has_fault = bool(fault.any())
    head = HEADER.pack(MAGIC, VERSION, FLAG_FAULT if has_fault else 0, 0, n, 0)
    parts = [head, seq.astype("<u8").tobytes(), np.asarray(t_s, dtype="<f8").tobytes(),
             np.ascontiguousarray(np.asarray(edge, dtype="<f8").reshape(n, N_SENSORS).T).tobytes()]
    if has_fault:
        parts.append(fault.astype("<u2").tobytes())
    return b"".join(parts)


def unpack(payload, max_batch: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None] | tuple[str, str]:
    """(seq int64, te, fault uint16 or None), or (reason, detail) where the message is
    rejected whole. ``te`` is [1 + sensors, n], a read-only view of ``payload``: row 0 the
    times, then one row per sensor (t and the sensors are one run of float64 on the wire, so
    that one comparison checks them all)."""
    if len(payload) < HEADER_BYTES:
        return "wrong_size", f"{len(payload)} bytes, shorter than the {HEADER_BYTES}-byte header"
    _, version, flags, res1, n, res2 = HEADER.unpack_from(payload)
    if version != VERSION:
        return "bad_header", f"version {version}, not {VERSION}"
    if flags & ~FLAG_FAULT or res1 or res2:
        return "bad_header", f"flags {flags:#x}, reserved {res1:#x} {res2:#x}"
    if n == 0:
        return "empty_batch", ""
    if n > max_batch:
        return "batch_too_long", f"{n} > {max_batch}"
    has_fault = bool(flags & FLAG_FAULT)
    size = HEADER_BYTES + n * (BYTES_PER_SAMPLE + (2 if has_fault else 0))
    if len(payload) != size:
        return "wrong_size", f"{len(payload)} bytes, header says {size} ({n} samples)"
    # as int64, a seq of 2**63 or more is negative; the mask takes it modulo 2**63
    seq = np.frombuffer(payload, "<i8", n, HEADER_BYTES) & _SEQ_MASK
    te = np.frombuffer(payload, "<f8", (1 + N_SENSORS) * n, HEADER_BYTES + 8 * n).reshape(1 + N_SENSORS, n)
    fault = np.frombuffer(payload, "<u2", n, HEADER_BYTES + BYTES_PER_SAMPLE * n) if has_fault else None
    return seq, te, fault


def plain_header(payload, max_batch: int) -> tuple[bytes, int, int] | None:
    """(the header, the message's size, n) of a well-formed batch of ``payload``'s n samples
    without a fault column, or None where ``payload``'s header is not one: the header a batch
    must start with, byte for byte, to be read with ``unpack_plain``."""
    if len(payload) < HEADER_BYTES:
        return None
    _, version, flags, res1, n, res2 = HEADER.unpack_from(payload)
    if version != VERSION or flags or res1 or res2 or not 0 < n <= max_batch:
        return None
    return HEADER.pack(MAGIC, VERSION, 0, 0, n, 0), HEADER_BYTES + n * BYTES_PER_SAMPLE, n


def unpack_plain(joined: bytes, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``unpack`` of k batches of n samples each, with the plain header (``plain_header``),
    joined end to end: (seq [k, n] int64, te [k, 1 + sensors, n]), te a read-only view."""
    rec = np.frombuffer(joined, _plain_dtype(n))
    return rec["seq"] & _SEQ_MASK, rec["te"]


_PLAIN: dict[int, np.dtype] = {}


def _plain_dtype(n: int) -> np.dtype:
    dt = _PLAIN.get(n)
    if dt is None:
        dt = _PLAIN[n] = np.dtype([("head", "V16"), ("seq", "<i8", (n,)),
                                   ("te", "<f8", (1 + N_SENSORS, n))])
    return dt
