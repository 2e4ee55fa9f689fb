"""``pip install swarm-ctl`` is the agent (and the reference simulation): the bare dependency
list pulls none of the extras' libraries, the agent and the CLI import and run with them
blocked, and a command that needs one says which extra to install."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
EXTRA_LIBS = ("dask", "distributed", "bokeh", "matplotlib", "mcap", "tabulate", "rotorpy")

BLOCKER = """
import importlib.abc, sys
BLOCKED = {blocked!r}
class Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {{name!r}} (blocked)", name=name)
        return None
sys.meta_path.insert(0, Blocker())
"""


def project() -> dict:
    return tomllib.loads((REPO / "pyproject.toml").read_text())["project"]


def names(requirements: list[str]) -> set[str]:
    return {re.split(r"[\[<>=!~; ]", r, maxsplit=1)[0].lower() for r in requirements}


def run_blocked(code: str, cwd: Path) -> subprocess.CompletedProcess:
    src = BLOCKER.format(blocked=EXTRA_LIBS) + code
    return subprocess.run([sys.executable, "-c", src], capture_output=True, text=True, cwd=cwd,
                          timeout=300)  # fmt: skip


def test_the_bare_install_pulls_no_extra():
    bare = names(project()["dependencies"])
    assert {"numpy", "pymavlink", "eclipse-zenoh"} <= bare  # premise: the agent's own
    assert not bare & {"dask", "bokeh", "matplotlib", "mcap", "tabulate", "rotorpy"}


def test_dev_is_every_extra_and_the_extras_hold_the_rest():
    extras = project()["optional-dependencies"]
    own = [r for r in extras["dev"] if r.startswith("swarm-ctl[")]
    assert len(own) == 1
    assert set(own[0].removeprefix("swarm-ctl[").removesuffix("]").split(",")) == set(extras) - {
        "dev"
    }
    assert names(extras["figures"]) == {"matplotlib"}
    assert names(extras["view"]) == {"bokeh", "mcap"}
    assert names(extras["sweep"]) == {"dask", "tabulate"}


def test_the_agent_and_the_cli_run_without_the_extras(tmp_path):
    r = run_blocked(
        "import sys\n"
        "import swarm_ctl.agent, swarm_ctl.cli, transports.zenoh_transport\n"
        "from swarm_ctl import cli\n"
        "try:\n"
        "    cli.main(['agent', '--help'])\n"
        "except SystemExit as e:\n"
        "    assert e.code == 0, e.code\n"
        f"rc = cli.main(['simulate', 'paper', '--no-figures', '--duration', '1', '--out', "
        f"{str(tmp_path / 'sim')!r}])\n"
        "assert rc == 0, rc\n"
        "assert not any(m.split('.')[0] in BLOCKED for m in sys.modules)\n",
        REPO,
    )
    assert r.returncode == 0, r.stderr
    assert "consensus:" in r.stdout  # premise: the simulation ran
    assert (tmp_path / "sim" / "trajectory.csv").exists()


def test_a_missing_extra_is_one_line_naming_it(tmp_path):
    r = run_blocked(
        "import sys\n"
        "from swarm_ctl import cli\n"
        f"sys.exit(cli.main(['simulate', 'paper', '--duration', '1', '--out', "
        f"{str(tmp_path / 'sim')!r}]))\n",
        REPO,
    )
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().splitlines() == [
        "swarm-ctl: error: figures need matplotlib: pip install 'swarm-ctl[figures]'"
    ]
    assert not (tmp_path / "sim" / "trajectory.csv").exists()  # refused before it ran
