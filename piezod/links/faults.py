"""Seeded frame faults any link can switch on: frames lost, corrupted, duplicated and delayed on sending."""

from __future__ import annotations

import math
from dataclasses import dataclass

from piezod.errors import InputError


@dataclass(frozen=True)
class FaultConfig:
    """Seeded frame faults on sending: each rate is the chance per frame."""

    drop: float = 0.0
    corrupt: float = 0.0
    duplicate: float = 0.0
    delay: float = 0.0
    delay_s: float = 0.005
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("drop", "corrupt", "duplicate", "delay"):
            rate = getattr(self, name)
            if isinstance(rate, bool) or not isinstance(rate, int | float) or not 0.0 <= rate <= 1.0:
                raise InputError(f"fault rate {name} must be from 0 to 1, not {rate!r}", field=name)
        if not (math.isfinite(self.delay_s) and self.delay_s >= 0):
            raise InputError(f"delay_s must be ≥ 0, not {self.delay_s!r}", field="delay_s")

    @property
    def active(self) -> bool:
        return any((self.drop, self.corrupt, self.duplicate, self.delay))
