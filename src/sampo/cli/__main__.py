"""``python -m sampo.cli``: the same as the ``sampo`` command."""

import sys

from sampo.cli import main

sys.exit(main())
