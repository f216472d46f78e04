"""VOKE: camera-based shape estimation for soft robots.

From your own code: :class:`ShapeSensor` (a trained run as a shape sensor) and
:class:`ShapeReading` (key points in metres in the base frame, with the latency), see
:mod:`voke.api`. They are imported on first use, so that ``import voke`` stays light.
"""

__version__ = "0.1.0"

#: Names this package exports from :mod:`voke.api`.
_API = ("ShapeReading", "ShapeSensor")


def __getattr__(name: str):
    if name in _API:
        from voke import api

        return getattr(api, name)
    raise AttributeError(f"module 'voke' has no attribute {name!r}")


__all__ = ["__version__", *_API]
