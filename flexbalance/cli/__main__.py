"""``python -m flexbalance.cli``: the ``flexbalance`` command."""

import sys

from . import main

sys.exit(main())
