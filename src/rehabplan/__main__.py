"""``python -m rehabplan``: the command line."""

import sys

from rehabplan.cli import main

sys.exit(main())
