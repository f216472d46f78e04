"""voke_align: AprilTag-based camera realignment for VOKE rigs.

From your own code: :func:`check_alignment` (``voke-align check`` on images you give) and its
:class:`AlignmentResult`, see :mod:`voke_align.api`; imported on first use.
"""

#: Names this package exports from :mod:`voke_align.api`.
_API = ("AlignmentResult", "check_alignment")


def __getattr__(name: str):
    if name in _API:
        from voke_align import api

        return getattr(api, name)
    raise AttributeError(f"module 'voke_align' has no attribute {name!r}")


__all__ = list(_API)
