"""``python -m rigtwin``: the same as the ``rigtwin`` command."""

import sys

from rigtwin.cli import main

sys.exit(main())
