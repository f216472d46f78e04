"""Datasets and motion capture.

The dataset format v1 with its reader, writer and validation (:mod:`voke.data.dataset`), the
motion-capture readers (:mod:`voke.data.mocap`), virtual segment frames from marker rings
(:mod:`voke.data.rings`), camera-to-mocap time synchronisation (:mod:`voke.data.sync`) and the
``voke dataset`` tools (:mod:`voke.data.tools`).
"""
