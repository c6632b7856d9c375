"""``python -m steptrack.cli``: the ``steptrack`` command."""

import sys

from . import main

sys.exit(main())
