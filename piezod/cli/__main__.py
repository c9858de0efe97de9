"""``python -m piezod.cli``: the ``piezod`` command."""

import sys

from piezod.cli import main

sys.exit(main())
