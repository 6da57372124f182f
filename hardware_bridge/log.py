"""Per-cycle CSV log. One row per control cycle, written and flushed before the next cycle.

Header (fixed): `t_s,angle_deg,velocity_deg_s,state,torque_cmd_nm,torque_meas_nm,fault`.
The file is opened line-buffered, so each row reaches the operating system as soon as it is
written: a crash or Ctrl-C loses at most the cycle in progress. Empty angle / measured torque mean
"no reply yet"; `fault` is empty until a trip, then `kind: detail`.
"""

from __future__ import annotations

HEADER = "t_s,angle_deg,velocity_deg_s,state,torque_cmd_nm,torque_meas_nm,fault"
COLUMNS = tuple(HEADER.split(","))


def _clean(text: str) -> str:
    # Keep the row one CSV line without quoting rules.
    return text.replace(",", ";").replace("\n", " ").replace("\r", " ").replace('"', "'")


class CycleLog:
    """Writes rows to `path` (created or truncated)."""

    def __init__(self, path):
        self.path = str(path)
        self._file = open(self.path, "w", buffering=1, encoding="utf-8", newline="\n")  # noqa: SIM115
        self._file.write(HEADER + "\n")
        self.rows = 0

    def write(
        self,
        t_s: float,
        angle_deg: float | None,
        velocity_deg_s: float,
        state: str,
        torque_cmd_nm: float,
        torque_meas_nm: float | None,
        fault: str = "",
    ) -> None:
        angle = "" if angle_deg is None else f"{angle_deg:.6f}"
        meas = "" if torque_meas_nm is None else f"{torque_meas_nm:.4f}"
        self._file.write(
            f"{t_s:.6f},{angle},{velocity_deg_s:.4f},{state},{torque_cmd_nm:.6f},"
            f"{meas},{_clean(fault)}\n"
        )
        self.rows += 1

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()
