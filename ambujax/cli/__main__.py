"""``python -m ambujax.cli``: the ``ambujax`` command."""

import sys

from . import main

sys.exit(main())
