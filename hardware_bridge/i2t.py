"""Continuous-torque (I²t) limit: the RMS torque over any window stays at or below the rated torque.

A motor's winding heats with the square of its current, so what its datasheet's *rated* (continuous)
torque bounds is the mean of τ² over the winding's thermal time, not the peak. The bridge needs
this limit most with firmware whose reply has no temperature (6-byte replies): then nothing else
would notice the motor overheating on a person's hip. Pure.

**Guarantee.** Each command holds for one cycle. For every run of `window_cycles` consecutive
cycles, Σ τ² ≤ `window_cycles` · rated². The history is kept in `bucket_cycles`-cycle sums (a few
hundred floats at 500 Hz, not 5000): any window of N = K·b cycles that ends in the current bucket
lies inside it and the K buckets before it, so the bridge allows in this cycle at most

    τ² ≤ N · rated² − (sum of the K completed buckets) − (the current bucket so far).

That is slightly conservative (the effective window is between N and N + b cycles): a steady
torque up to rated · √(N / (N + b)) is never reduced (99.5 % of rated with the defaults, 100
buckets). Starting cold, the full peak is allowed for about N · (rated/peak)² cycles
(AK70-10 over 10 s: about 1.1 s at 24.8 N·m), then the limit settles at the rated torque.
"""

from __future__ import annotations

import dataclasses
import math


@dataclasses.dataclass(frozen=True)
class ContinuousTorqueLimit:
    """`rated_nm` over windows of `window_cycles` cycles, history in `bucket_cycles` sums."""

    rated_nm: float
    window_cycles: int
    bucket_cycles: int

    def __post_init__(self):
        if self.window_cycles % self.bucket_cycles or self.window_cycles < self.bucket_cycles:
            raise ValueError("window_cycles must be a positive multiple of bucket_cycles")

    @classmethod
    def from_seconds(
        cls, rated_nm: float, window_s: float, rate_hz: float, buckets: int = 100
    ) -> ContinuousTorqueLimit:
        bucket = max(1, round(window_s * rate_hz / buckets))
        return cls(rated_nm, bucket * max(1, round(window_s * rate_hz / bucket)), bucket)

    @property
    def buckets(self) -> int:
        return self.window_cycles // self.bucket_cycles

    @property
    def budget(self) -> float:
        """Σ τ² (N²·m²·cycles) that any window may hold."""
        return self.window_cycles * self.rated_nm**2


@dataclasses.dataclass(frozen=True)
class ContinuousTorqueState:
    """Completed bucket sums (oldest first), the current bucket's sum and its cycle count."""

    completed: tuple = ()
    completed_sum: float = 0.0
    current: float = 0.0
    cycles_in_current: int = 0


def allowed_torque_nm(state: ContinuousTorqueState, limit: ContinuousTorqueLimit) -> float:
    """The largest |τ| this cycle may command without breaking the guarantee."""
    room = limit.budget - state.completed_sum - state.current
    return math.sqrt(room) if room > 0.0 else 0.0


def limit_torque(
    state: ContinuousTorqueState, torque_nm: float, limit: ContinuousTorqueLimit
) -> tuple[ContinuousTorqueState, float]:
    """Clamp `torque_nm` to the allowed magnitude, account for it; (next state, torque)."""
    allowed = allowed_torque_nm(state, limit)
    # The tolerance keeps a request exactly at the bound from being shaved by rounding.
    if abs(torque_nm) > allowed * (1.0 - 1e-12):
        torque_nm = math.copysign(allowed * (1.0 - 1e-12), torque_nm)
    return account(state, torque_nm, limit), torque_nm


def account(
    state: ContinuousTorqueState, torque_nm: float, limit: ContinuousTorqueLimit
) -> ContinuousTorqueState:
    """Add one cycle of `torque_nm` to the history."""
    current = state.current + torque_nm * torque_nm
    cycles = state.cycles_in_current + 1
    if cycles < limit.bucket_cycles:
        return dataclasses.replace(state, current=current, cycles_in_current=cycles)
    completed = (*state.completed, current)[-limit.buckets :]
    # Summed afresh once per bucket, so rounding does not accumulate over a long session.
    return ContinuousTorqueState(completed, math.fsum(completed), 0.0, 0)


def rms_nm(state: ContinuousTorqueState, limit: ContinuousTorqueLimit) -> float:
    """RMS torque over the stored history (for logs and status lines)."""
    cycles = len(state.completed) * limit.bucket_cycles + state.cycles_in_current
    return math.sqrt((state.completed_sum + state.current) / cycles) if cycles else 0.0
