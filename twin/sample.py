"""One sensor sample of one actuator, as the twin sees it after decoding (SI inside).

A value of NaN means the sensor gave nothing usable at this sample (dropout, a fault bit set,
out of range); ``fault`` says which sensors and why, bit by bit (``SENSOR_BITS``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

# Sensor channels in wire order; the bit of each in ``Sample.fault`` is its index.
SENSORS: tuple[str, ...] = (
    "p_pump_pa", "p_cyl_pa", "p_tank_pa", "x_m", "q_pump_m3_per_s", "valve_cmd",
    "t_oil_c", "n_shaft_rad_per_s", "tq_shaft_nm",
)
SENSOR_BITS: dict[str, int] = {name: 1 << i for i, name in enumerate(SENSORS)}

NAN = math.nan


@dataclass(slots=True)
class Sample:
    """Measured values at sender time ``t_s`` (s). ``valve_cmd`` is the spool command in
    [-1, 1] (+ lifts, - lowers, 0 holds); ``n_shaft_rad_per_s`` the pump shaft speed."""

    t_s: float
    seq: int = 0
    p_pump_pa: float = NAN
    p_cyl_pa: float = NAN
    p_tank_pa: float = NAN
    x_m: float = NAN
    q_pump_m3_per_s: float = NAN
    valve_cmd: float = NAN
    t_oil_c: float = NAN
    n_shaft_rad_per_s: float = NAN
    tq_shaft_nm: float = NAN
    fault: int = 0  # OR of SENSOR_BITS for sensors the sender flagged faulty
    actuator: str = field(default="")  # "machine/actuator" or "node<n>"

    def values(self) -> tuple[float, ...]:
        return tuple(getattr(self, n) for n in SENSORS)


SEQ_SPAN = 2**63  # a counter past int64 (Zenoh allows 0..2**64) is taken modulo this


def seq_array(seqs: list[int]) -> np.ndarray:
    """Sequence numbers as int64; one of 2**63 or more is reduced modulo 2**63 (the twin uses
    only a counter's steps, modulo its 8-bit or other power-of-two wrap)."""
    try:
        return np.array(seqs, dtype=np.int64)
    except OverflowError:
        return np.array([q % SEQ_SPAN for q in seqs], dtype=np.int64)


@dataclass
class SampleColumns:
    """Consecutive samples of one actuator as arrays (what ``ActuatorTwin.feed_arrays`` takes)."""

    actuator: str
    seq: np.ndarray
    t_s: np.ndarray
    values: np.ndarray  # (n, len(SENSORS)) SI, NaN = no reading
    faulty: np.ndarray  # (n, len(SENSORS)) sender fault bits
    clock: str = "sender"  # CAN frames carry no sender time: their sample clock is the seq

    def __len__(self) -> int:
        return len(self.seq)


_BIT_MASKS = np.array([1 << i for i in range(len(SENSORS))], dtype=np.int64)


def fault_bits(fault) -> np.ndarray:
    """``Sample.fault`` words (n,) as an (n, len(SENSORS)) bool matrix, bit i in column i."""
    return (np.asarray(fault, dtype=np.int64)[:, None] & _BIT_MASKS) != 0


def fault_words(faulty: np.ndarray) -> np.ndarray:
    """``fault_bits`` undone: an (n, len(SENSORS)) bool matrix as (n,) int64 ``Sample.fault`` words."""
    return (np.asarray(faulty, dtype=np.int64) * _BIT_MASKS).sum(axis=1)


def columns_from_samples(actuator: str, samples: list[Sample], clock: str = "sender") -> SampleColumns:
    n = len(samples)
    vals = np.array([s.values() for s in samples], dtype=float).reshape(n, len(SENSORS))
    return SampleColumns(actuator, seq_array([s.seq for s in samples]),
                         np.array([s.t_s for s in samples], dtype=float), vals,
                         fault_bits([s.fault for s in samples]), clock)


def samples_from_columns(cols: SampleColumns) -> list[Sample]:
    """``columns_from_samples`` undone: one Sample per row, ``fault`` the OR of its flagged
    sensors' bits."""
    return [Sample(t, q, *v, fault=f, actuator=cols.actuator)
            for t, q, v, f in zip(cols.t_s.tolist(), cols.seq.tolist(), cols.values.tolist(),
                                  fault_words(cols.faulty).tolist())]
