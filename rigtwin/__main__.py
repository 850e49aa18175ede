"""``python -m rigtwin``: the same command line as the ``rigtwin`` script."""

import sys

from rigtwin.cli import main

sys.exit(main())
