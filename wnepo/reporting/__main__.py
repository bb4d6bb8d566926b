"""``python -m wnepo.reporting MULTIRUN_DIR ...``: the ``wnepo-report`` command."""

import sys

from wnepo.reporting.cli import main

sys.exit(main())
