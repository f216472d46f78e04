"""The VOKE web app (``voke-align serve``): guided realignment in the browser, then the live view.

The only code in VOKE that imports viser; the command that serves it is
:mod:`voke_align.cli.serve`, which this package does not know. Modules:

- :mod:`~voke_align.app.app`: :class:`~voke_align.app.app.VokeApp`, which wires a frame source,
  the realignment monitor (:mod:`voke_align.monitor`: tag detection, board pose and comparison
  off the UI thread, without viser), the viser server, both views and the hand-over together;
  saving and reading the reference go through :mod:`voke_align.realign`;
- :mod:`~voke_align.app.scene`: the 3D scene in the base frame (board, robot, frustums, key
  points);
- :mod:`~voke_align.app.realign_view`, :mod:`~voke_align.app.live_view`: the two control panels,
  and the live pipeline's viser sink;
- :mod:`~voke_align.app.overlay`: the images the panels show (pure numpy/OpenCV);
- :mod:`~voke_align.app.demo`: what ``--demo`` serves with, and the demo model it prepares in
  the background on first start.
"""
