"""The one exception type for input the bridge refuses.

The command line turns a `BadInputError` into a single stderr line and exit status 2, so every
message here must name the field and fit on one line (no tracebacks for bad files).
"""

from __future__ import annotations


class BadInputError(ValueError):
    """A file or option the bridge refuses to run with.

    **Arguments:**

    - `field`: dotted path of the offending field (`params.D2`, `limits.max_torque_nm`, `--rate`),
      or `"file"` when the file itself is the problem.
    - `message`: what is wrong, one line.
    - `source`: the file or option the field belongs to, if any.
    """

    def __init__(self, field: str, message: str, source: str | None = None):
        self.field = field
        self.message = " ".join(str(message).split())  # one line, always
        self.source = source
        super().__init__(str(self))

    def with_source(self, source: str) -> BadInputError:
        return BadInputError(self.field, self.message, source)

    def __str__(self) -> str:
        prefix = f"{self.source}: " if self.source else ""
        return f"{prefix}{self.field}: {self.message}"
