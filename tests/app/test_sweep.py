"""``swarm-ctl sweep``: spec validation (one-line errors), a grid on a real local Dask cluster
and in-process, one CSV whose rows are the simulations' own metrics."""

import csv

import numpy as np
import pytest

from swarm_ctl import cli, config, report, sim, sweep
from swarm_ctl.config import ConfigError

SPEC = """
config = "paper"
trials = 2
duration_s = 0.5
[grid]
"learning.enabled" = [true, false]
[[configs]]
name = "kanayama"
overrides = { controller = { applied = "kanayama" }, learning = { enabled = false } }
"""


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        ('colour = "red"\n[grid]\n"learning.mu" = [0.9]', r"colour: unknown key"),
        ("trials = 0\n[grid]\n\"learning.mu\" = [0.9]", r"trials = 0: must be an integer"),
        ('[grid]\n"learning.mu" = 0.9', r"grid\.learning\.mu = 0\.9: must be a non-empty list"),
        ('[grid]\n"mu" = [0.9]', r"grid\.mu: must be a dotted key"),
        ("duration_s = 1.0", r"no configurations"),
        ('[grid]\n"learning.mu" = [2.0]',
         r"configuration 'learning\.mu=2\.0': .*learning\.mu = 2\.0: must be <= 1\.0"),
        ('[[configs]]\nname = "a"\n[[configs]]\nname = "a"', r"name 'a' appears twice"),
    ],
)  # fmt: skip
def test_bad_specs_are_one_line_errors(tmp_path, text, pattern):
    p = tmp_path / "spec.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=pattern) as exc:
        sweep.load_spec(p)
    assert "\n" not in str(exc.value)


def test_cli_sweep_bad_spec_exits_2(tmp_path, capsys):
    p = tmp_path / "spec.toml"
    p.write_text('[grid]\n"learning.init" = ["best"]')
    assert cli.main(["sweep", str(p), "--out", str(tmp_path), "--scheduler", "serial"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "learning.init = 'best'" in err[0]


@pytest.mark.timeout(180)
@pytest.mark.parametrize("scheduler", ["serial", None])
def test_sweep_grid_writes_one_csv_of_the_simulations_metrics(tmp_path, scheduler):
    """None = a real LocalCluster (one worker process on 127.0.0.1)."""
    p = tmp_path / "spec.toml"
    p.write_text(SPEC)
    res = sweep.sweep(p, tmp_path, scheduler=scheduler, workers=1, progress=False)
    assert list(res) == ["learning.enabled=True", "learning.enabled=False", "kanayama"]
    with open(tmp_path / "sweep.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 3 * 2
    assert {r["config"] for r in rows} == set(res)
    # the rows are the metrics of the same simulation run directly
    sc = config.load("paper", {"timing": {"duration_s": 0.5}, "learning": {"enabled": False}})
    direct = sim.simulate(sc, sim.initial_poses(sc, 2, randomise=True))
    for m in range(2):
        want = report.run_metrics(direct, m)["consensus_metrics"]["J_undisc"]
        got = [r for r in rows if r["config"] == "learning.enabled=False"][m]
        assert float(got["J_undisc"]) == pytest.approx(want, rel=1e-12)
        assert got["trial"] == str(m)
    frozen = [float(r["actor_dist_mean"]) for r in rows if r["config"] == "learning.enabled=False"]
    np.testing.assert_allclose(frozen, 0.7)  # own value x0.3, frozen: exactly where it started


def test_sweep_and_reproduce_use_locked_run_folders(tmp_path, monkeypatch):
    """No --out: a new runs/sweep/<spec name>/<UTC time>/ with ``latest`` and the spec copied;
    a folder another run holds is refused in one line before anything runs (reproduce too)."""
    from swarm_ctl import reproduce, runs

    monkeypatch.chdir(tmp_path)
    p = tmp_path / "tiny.toml"
    p.write_text(
        'config = "paper"\ntrials = 1\nduration_s = 0.05\n[grid]\n"learning.enabled" = [false]\n'
    )
    sweep.sweep(p, scheduler="serial", progress=False)
    latest = tmp_path / "runs" / "sweep" / "tiny" / "latest"
    assert latest.resolve().name.endswith("Z") and (latest / "sweep.csv").exists()
    assert (latest / "spec.toml").read_text() == p.read_text()
    busy = tmp_path / "busy"
    with runs.RunLock(busy):
        for call in (lambda: sweep.sweep(p, busy, scheduler="serial", progress=False),
                     lambda: reproduce.reproduce("paper", busy, trials=1, scheduler="serial",
                                                 progress=False)):  # fmt: skip
            with pytest.raises(ConfigError, match="another run") as exc:
                call()
            assert "\n" not in str(exc.value)
    assert not (busy / "sweep.csv").exists() and not (busy / "tables.txt").exists()
