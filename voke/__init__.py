"""VOKE: camera-based shape estimation for soft robots."""

__version__ = "0.1.0"
