"""The error that bad configuration input raises.

It lives apart from :mod:`voke.config` so that :mod:`voke.builtin` (which finds built-in configs
by name) can raise it while :mod:`voke.config` uses :mod:`voke.builtin` to load them. Import it
from :mod:`voke.config`, which re-exports it.
"""

from __future__ import annotations


class ConfigError(ValueError):
    """A config file (or dict) does not match its dataclass; the message names file and key."""


__all__ = ["ConfigError"]
