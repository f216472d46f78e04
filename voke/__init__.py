"""VOKE: camera-based shape estimation for soft robots.

From your own code: :class:`ShapeSensor` (a trained run as a shape sensor) and
:class:`ShapeReading` (key points in metres in the base frame, with the latency), see
:mod:`voke.api`. They are imported on first use, so that ``import voke`` stays light.
"""

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the names type checkers see (explicit re-exports); at run time
    # __getattr__ imports them
    from voke.api import ShapeReading as ShapeReading
    from voke.api import ShapeSensor as ShapeSensor

__version__ = "0.1.0"

#: Names this package exports from :mod:`voke.api`.
_API = ("ShapeReading", "ShapeSensor")


def __getattr__(name: str) -> object:
    if name in _API:
        from voke import api

        return getattr(api, name)
    raise AttributeError(f"module 'voke' has no attribute {name!r}")


__all__ = ["__version__", *_API]
