"""``python -m swarm_ctl`` = the ``swarm-ctl`` console script."""

import sys

from swarm_ctl.cli import main

sys.exit(main())
