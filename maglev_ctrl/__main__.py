"""``python -m maglev_ctrl``: the ``maglev-ctrl`` command."""

import sys

from .cli import main

sys.exit(main())
