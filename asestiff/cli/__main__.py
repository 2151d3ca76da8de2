"""``python -m asestiff.cli``: the ``asestiff`` command."""

import sys

from . import main

sys.exit(main())
