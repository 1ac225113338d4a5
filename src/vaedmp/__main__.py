"""``python -m vaedmp``: the ``vaedmp`` command."""

import sys

from vaedmp.cli import main

sys.exit(main())
