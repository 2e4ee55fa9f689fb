"""Text output by libraries: tables that fit a terminal (tabulate), labelled progress (tqdm)."""

from __future__ import annotations

import io

from swarm_ctl import report, sim


def test_a_wide_table_is_cut_into_column_blocks_that_fit_and_keep_every_cell_whole():
    header = ["metric", *[f"variant {i}" for i in range(9)]]
    rows = [[f"metric {r}", *[f"{r}.{i}23 ± 0.45 [1/10 div.]" for i in range(9)]] for r in range(4)]
    full = report.format_table("T", header, rows)
    assert max(len(ln) for ln in full.splitlines()) > 200  # premise: too wide for a terminal
    cut = report.format_table("T", header, rows, width=90)
    lines = cut.splitlines()
    assert lines[0] == "T" and max(len(ln) for ln in lines) <= 90
    for r in rows:  # every cell, unbroken, exactly once; the label column in every block
        for cell in r[1:]:
            assert cut.count(cell) == 1, cell
        assert cut.count(r[0]) == cut.count("metric 0") >= 2
    assert report.format_table("T", header[:2], [r[:2] for r in rows], width=90).count("\n\n") == 0


def test_progress_bar_shows_its_label_after_a_second(monkeypatch):
    buf = io.StringIO()
    monkeypatch.setattr(sim.sys, "stderr", buf)
    bar = sim.Progress(100, "[3/12] t2/corrected/sgd")
    bar.bar.start_t -= 2.0  # as if the run had taken two seconds already (tqdm's delay = 1 s)
    bar.update(50)
    bar.close()
    text = buf.getvalue()
    assert "[3/12] t2/corrected/sgd" in text and "100/100" in text
