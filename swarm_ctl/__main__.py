"""``python -m swarm_ctl`` = the ``swarm-ctl`` console script."""

from swarm_ctl.cli import run

run()
