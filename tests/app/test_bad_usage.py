"""Every row of the table of bad inputs in docs/configuration.md: the one-line error and exit
status 2, no traceback, nothing started (the port, folder and --count rows are in
tests/app/test_runs.py)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from swarm_ctl import cli, config

PAPER = config.resolve("paper").read_text()

# (README row, command, edit of paper.toml (old, new) or None, expected error, regex)
CASES = [
    ("unknown key", "simulate", ("alpha = 1.5", "alpah = 1.5"),
     r"observer\.alpah: unknown key \(allowed here: .*alpha.*\)"),
    ("wrong type", "simulate", ("dt_s = 0.005", 'dt_s = "fast"'),
     r"timing\.dt_s = 'fast': must be of type float"),
    ("negative period", "simulate", ("dt_s = 0.005", "dt_s = -0.005"),
     r"timing\.dt_s = -0\.005: must be > 0\.0"),
    ("graph without a spanning tree", "simulate", ("pins = [[1, 1.0]]", "pins = []"),
     r"graph: no spanning tree rooted at the leader: followers \[1, 2, 3\] cannot be reached"),
    ("self loop", "simulate", ("[3, 1, 1.0]", "[3, 3, 1.0]"), r"graph: edge \(3, 3\): self loop"),
    ("duplicate ports", "launch", ("[trials]", "[swarm]\ngcs_port = 14541\n\n[trials]"),
     r"swarm\.api_port_base = 14540 and swarm\.gcs_port = 14541: port ranges overlap"),
    ("unknown personality", "simulate", ('personality = "ardupilot"', 'personality = "inav"'),
     r"vehicle\.personality = 'inav': must be one of ardupilot, px4"),
    ("start before the vehicles can hover", "launch", ("[trials]", "[swarm]\nstart_s = 1.0\n\n[trials]"),
     r"swarm\.start_s = 1\.0: must be >= 7\.0 s for a ardupilot climb"),
    ("missing file", "simulate", None, r"nope\.toml: no such config file"),
    ("not TOML", "simulate", ("[timing]", "[timing"), r"not valid TOML"),
]  # fmt: skip


@pytest.mark.parametrize(("row", "cmd", "edit", "pattern"), CASES, ids=[c[0] for c in CASES])
def test_bad_input_gives_one_line_and_status_2(tmp_path, capsys, row, cmd, edit, pattern):
    if edit is None:
        path = tmp_path / "nope.toml"
    else:
        old, new = edit
        assert old in PAPER, f"the docs' row {row!r} edits text that paper.toml no longer has"
        path = tmp_path / "bad.toml"
        path.write_text(PAPER.replace(old, new, 1))
    out = tmp_path / "out"
    assert cli.main([cmd, str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("swarm-ctl: error: ")
    assert re.search(pattern, err[0]), err[0]
    assert "Traceback" not in err[0]
    assert not (out / "logs").exists()  # nothing was started


@pytest.mark.parametrize(("ids", "message"), [
    ("9", "--id = 9: must be 0 (leader) .. 3"),
    ("1-4", "--id = 1-4: must be 0 (leader) .. 3"),
    ("1,x", "--id = '1,x': give an id, a list (1,2,5) or a range (1-4)"),
    ("1,2,1", "--id = 1,2,1: an agent listed twice"),
])  # fmt: skip
def test_agent_ids_out_of_range_or_malformed(capsys, ids, message):
    assert cli.main(["agent", "paper", "--id", ids]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


@pytest.mark.parametrize("k", ["0", "two"])
def test_agents_per_process_below_one_or_not_a_number(tmp_path, capsys, k):
    out = str(tmp_path / "o")
    assert cli.main(["launch", "paper", "--out", out, "--agents-per-process", k]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert f"--agents-per-process = {k}: must be an integer >= 1 or auto" in err[0], err
    assert not (tmp_path / "o").exists()  # nothing started


def test_agents_per_process_auto_is_one_process_per_core_but_one():
    from swarm_common.cpus import usable_cpus
    from swarm_ctl.launch import per_process

    sc = config.load("paper")  # 4 agents
    assert per_process("auto", sc) == -(-4 // max(1, usable_cpus() - 1))
    assert per_process(3, sc) == 3 and per_process("2", sc) == 2


def test_unknown_personality_on_the_command_line_is_refused_by_argparse(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["launch", "--personality", "inav"])
    assert exc.value.code == 2
    assert "invalid choice: 'inav'" in capsys.readouterr().err


def test_the_docs_list_every_row():
    doc = (Path(__file__).resolve().parents[2] / "docs" / "configuration.md").read_text()
    for row, *_ in CASES:
        assert f"| {row} |" in doc, row
