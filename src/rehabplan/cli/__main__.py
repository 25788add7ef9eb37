"""``python -m rehabplan.cli``: the command line."""

import sys

from rehabplan.cli import main

sys.exit(main())
