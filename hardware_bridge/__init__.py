"""hardware_bridge — plays a jaxswing torque profile on an AK70-10 hip exoskeleton from a Pi.

Runs with numpy + python-can (+ jsonschema) only; it never imports JAX or jaxswing. The pure core
(profile evaluator, AK70-10 codec, swing state machine, safety supervisor) is importable without
touching a CAN bus; `jaxswing` uses `SCHEMA_PATH` and `evaluate_profile` to check what it writes.
"""

from hardware_bridge.ak70 import (
    ENTER_MOTOR_MODE,
    EXIT_MOTOR_MODE,
    SET_ZERO,
    Ak70Reply,
    pack_command,
    unpack_reply,
)
from hardware_bridge.errors import BadInputError
from hardware_bridge.profile import (
    SCHEMA_ID,
    SCHEMA_PATH,
    Profile,
    evaluate_profile,
    load_profile,
    load_schema,
    validate_profile,
)

__version__ = "0.2.0"

__all__ = [
    "ENTER_MOTOR_MODE",
    "EXIT_MOTOR_MODE",
    "SCHEMA_ID",
    "SCHEMA_PATH",
    "SET_ZERO",
    "Ak70Reply",
    "BadInputError",
    "Profile",
    "__version__",
    "evaluate_profile",
    "load_profile",
    "load_schema",
    "pack_command",
    "unpack_reply",
    "validate_profile",
]
