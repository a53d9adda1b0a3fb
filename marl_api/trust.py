"""The one opt-in for files that cannot be verified: checkpoints and exports of the formats from
before checksums. Reading one is refused unless the caller asks, from Python with
`allow_unchecked=True`, or for any command with the environment variable
`MARL_API_ALLOW_UNCHECKED=1`. A file of the current format is always verified; no opt-in skips it.
"""

from __future__ import annotations

import os

ALLOW_UNCHECKED = "MARL_API_ALLOW_UNCHECKED"
HOW = f"set {ALLOW_UNCHECKED}=1 (from Python: allow_unchecked=True) to read it all the same"


def unchecked_allowed(allow_unchecked: bool | None = None) -> bool:
    """`allow_unchecked`, or when it is None, whether `MARL_API_ALLOW_UNCHECKED` is set (not 0)."""
    if allow_unchecked is not None:
        return allow_unchecked
    return os.environ.get(ALLOW_UNCHECKED, "") not in ("", "0")
