"""The run's sidecar, `<log>.json`: what a lab needs to trust and reproduce a log later.

Written before the motor is enabled (so that even a run that dies has it) and rewritten at the
end with how it ended. Fields: `schema`, `started_utc` (ISO 8601), `command_line`, `profile`
(`path`, `sha256` of the file's bytes, `content`: the file's text), `motor_config` (`path` and the
parsed file), `limits` (what the run enforced), `bridge_version`, `host`, `log` (`path`,
`columns` with a note on each), and at the end `end` (`ended_utc`, `exit_status`, `reason`,
`fault`, `shutdown_problems`, loop statistics).
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import json
import os
import platform
import socket
import sys
from pathlib import Path

from hardware_bridge.log import COLUMN_NOTES, COLUMNS

SCHEMA = "hardware_bridge.run/1"


def utc_now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="milliseconds")


def sidecar_path(log_path) -> Path:
    return Path(f"{log_path}.json")


def host_info() -> dict:
    return {
        "hostname": socket.gethostname(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "python": sys.version.split()[0],
        "pid": os.getpid(),
    }


def _jsonable(value):
    if dataclasses.is_dataclass(value):
        return {k: _jsonable(v) for k, v in dataclasses.asdict(value).items()}
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, float) and value in (float("inf"), float("-inf")):
        return None
    return value


def start_document(
    *, command_line, profile_path, motor_config, limits, log_path, options: dict, version: str
) -> dict:
    raw = Path(profile_path).read_bytes()
    return {
        "schema": SCHEMA,
        "started_utc": utc_now(),
        "command_line": list(command_line),
        "profile": {
            "path": str(profile_path),
            "sha256": hashlib.sha256(raw).hexdigest(),
            "content": raw.decode("utf-8", errors="replace"),
        },
        "motor_config": {"path": motor_config.source, "content": motor_config.doc},
        "limits": _jsonable(limits),
        "options": _jsonable(options),
        "bridge_version": version,
        "host": host_info(),
        "log": {"path": str(log_path), "columns": {c: COLUMN_NOTES[c] for c in COLUMNS}},
        "end": None,
    }


def write(path, document: dict) -> None:
    """Write atomically (a crash mid-write leaves the previous version, never half a file)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(_jsonable(document), indent=1) + "\n", encoding="utf-8")
    os.replace(tmp, path)
