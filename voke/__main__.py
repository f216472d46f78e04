"""``python -m voke`` (also ``torchrun -m voke train ...``)."""

import sys

from voke.cli import main

sys.exit(main())
