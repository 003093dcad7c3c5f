"""What a benchmark's JSON says about the machine it ran on."""

from __future__ import annotations

import os
import platform
from typing import Any


def machine(**extra: str) -> dict[str, Any]:
    """The platform, the CPU count and the Python version, then `extra` (e.g. torch's)."""
    return {
        "platform": platform.platform(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        **extra,
    }
