"""Per-cycle CSV log, written off the control thread, and the live status line.

Header: the original seven columns, unchanged because jaxswing's log analysis reads them, then the
appended ones: `t_s,angle_deg,velocity_deg_s,state,torque_cmd_nm,torque_meas_nm,fault,
temperature_c,error_code,reply_age_ms,lateness_ms,beat`. Empty angle / measured torque mean "no reply
yet"; empty temperature / error code mean the firmware does not report them (6-byte replies);
`fault` is empty until a trip, then `kind: detail`. `torque_meas_nm` is the firmware's torque
estimate (its current times its torque constant) times the motor config's
`torque_constant_correction`: an estimate, not a torque sensor.

`CycleLog` writes each row as it is given, line-buffered, so a crash loses at most the row in
progress. `BackgroundLog` moves that work (formatting and the write system call, which can block
on an SD card for milliseconds) to a thread of its own: the control loop only appends a tuple to
a queue. On every way out the queue is drained before the file is closed.
"""

from __future__ import annotations

import queue
import sys
import threading

LEGACY_HEADER = "t_s,angle_deg,velocity_deg_s,state,torque_cmd_nm,torque_meas_nm,fault"
APPENDED_COLUMNS = ("temperature_c", "error_code", "reply_age_ms", "lateness_ms", "beat")
HEADER = LEGACY_HEADER + "," + ",".join(APPENDED_COLUMNS)
COLUMNS = tuple(HEADER.split(","))
COLUMN_NOTES = {
    "t_s": "seconds since the loop started (monotonic clock)",
    "angle_deg": "hip angle, flexion positive (empty: no reply yet)",
    "velocity_deg_s": "filtered hip angular velocity",
    "state": "FORWARD or BACKWARD (torque only in FORWARD)",
    "torque_cmd_nm": "hip torque commanded in this cycle, after every limit",
    "torque_meas_nm": "the firmware's torque estimate (current x its torque constant) x the "
    "motor config's torque_constant_correction; an estimate, not a torque sensor",
    "fault": "empty until a trip, then 'kind: detail'",
    "temperature_c": "motor temperature in its reply (empty: not reported by this firmware)",
    "error_code": "motor error code in its reply (empty: not reported by this firmware)",
    "reply_age_ms": "age of the newest motor reply when the cycle used it",
    "lateness_ms": "how late the cycle started after its tick",
    "beat": "1 in the cycle a metronome beat was due (every 1/frequency_hz s from the loop "
    "start: a swing reversal), else 0; logged whatever --metronome emits it through",
}


def _clean(text: str) -> str:
    # Keep the row one CSV line without quoting rules.
    return text.replace(",", ";").replace("\n", " ").replace("\r", " ").replace('"', "'")


def _num(value, fmt: str) -> str:
    return "" if value is None else format(value, fmt)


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
        temperature_c: float | None = None,
        error_code: int | None = None,
        reply_age_ms: float | None = None,
        lateness_ms: float | None = None,
        beat: int = 0,
    ) -> None:
        self._file.write(
            f"{t_s:.6f},{_num(angle_deg, '.6f')},{velocity_deg_s:.4f},{state},"
            f"{torque_cmd_nm:.6f},{_num(torque_meas_nm, '.4f')},{_clean(fault)},"
            f"{_num(temperature_c, '.0f')},{_num(error_code, 'd')},"
            f"{_num(reply_age_ms, '.3f')},{_num(lateness_ms, '.3f')},{beat:d}\n"
        )
        self.rows += 1

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()


class StatusLine:
    """One line on a terminal, rewritten a few times a second: state, angle, torque,
    temperature, on-time rate. Does nothing when the stream is not a terminal."""

    def __init__(self, period_s: float, stream=None, every_s: float = 0.2):
        self.stream = sys.stderr if stream is None else stream
        self.enabled = bool(getattr(self.stream, "isatty", lambda: False)())
        self.late_bound_ms = 0.5 * period_s * 1e3
        self.every_s = every_s
        self._next_t_s = 0.0
        self._rows = self._on_time = 0
        self._shown = False

    def update(self, t_s, angle_deg, state, torque_cmd_nm, temperature_c, lateness_ms) -> None:
        if not self.enabled:
            return
        self._rows += 1
        self._on_time += lateness_ms is None or lateness_ms <= self.late_bound_ms
        if t_s < self._next_t_s:
            return
        self._next_t_s = t_s + self.every_s
        angle = "  --  " if angle_deg is None else f"{angle_deg:6.1f}"
        temp = "--" if temperature_c is None else f"{temperature_c:.0f}"
        self.stream.write(
            f"\r{t_s:8.1f} s {state:8s} angle {angle} deg  torque {torque_cmd_nm:6.2f} N*m  "
            f"temp {temp} C  on-time {100.0 * self._on_time / self._rows:5.1f} %  "
        )
        self.stream.flush()
        self._shown = True

    def close(self) -> None:
        if self._shown:
            self.stream.write("\n")
            self.stream.flush()
            self._shown = False


class BackgroundLog:
    """`CycleLog.write`'s signature, but the row is queued and written by a thread.

    Create it before the control thread switches to SCHED_FIFO, so the writer stays at normal
    priority and never competes with the loop. A write error is raised by the next `write` (or
    by `close`), so a full disk still stops the run.
    """

    def __init__(self, log: CycleLog, status: StatusLine | None = None):
        self.log = log
        self.path = log.path
        self.status = status
        self.error: BaseException | None = None
        self._queue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="bridge-log", daemon=True)
        self._thread.start()

    @property
    def rows(self) -> int:
        return self.log.rows

    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            if isinstance(item, threading.Event):
                item.set()
                continue
            args, kwargs = item
            try:
                self.log.write(*args, **kwargs)
                if self.status is not None:
                    self.status.update(
                        args[0],
                        args[1],
                        args[3],
                        args[4],
                        kwargs.get("temperature_c"),
                        kwargs.get("lateness_ms"),
                    )
            except BaseException as exc:  # noqa: BLE001 - reported to the loop by write()
                self.error = exc

    def write(self, *args, **kwargs) -> None:
        if self.error is not None:
            raise OSError(f"log {self.path}: {self.error}")
        self._queue.put((args, kwargs))

    def flush(self, timeout_s: float = 5.0) -> None:
        """Wait until every queued row is in the file (the thread keeps running)."""
        done = threading.Event()
        self._queue.put(done)
        done.wait(timeout_s)

    def close(self, timeout_s: float = 5.0) -> None:
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join(timeout_s)
        if self.status is not None:
            self.status.close()
        self.log.close()
