"""The launch's child processes: started in process groups of their own that die with the
launcher, stopped in order, and the two log files the launcher reads while they run (the tail
of an agent's CSV, the plant log's armed flags)."""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # runs in the child between fork and exec
    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


@dataclass
class Child:
    """One child process of the run."""

    name: str
    proc: subprocess.Popen
    log: Path


def tail_row(path: Path) -> list[str] | None:
    """The last complete line of a CSV (cheap: reads the end of the file)."""
    try:
        with open(path, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - 4096))
            lines = fh.read().decode(errors="replace").split("\n")
    except OSError:
        return None
    complete = [ln for ln in lines[:-1] if ln]
    if len(complete) < 1 or complete[-1].startswith("tick"):
        return None
    return complete[-1].split(",")


def plant_armed(path: Path, n_vehicles: int) -> list[bool] | None:
    """The armed flag of every vehicle in the plant log's last complete tick (None: no tick)."""
    try:
        with open(path, "rb") as fh:
            header = fh.readline().decode().strip().split(",")
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - 512 * (n_vehicles + 2)))
            lines = fh.read().decode(errors="replace").split("\n")[1:-1]
    except OSError:
        return None
    if "armed" not in header:
        return None
    rows = [ln.split(",") for ln in lines if ln and not ln.startswith("tick")]
    if len(rows) < n_vehicles:
        return None
    last = rows[-1][0]
    tick = [r for r in rows if r[0] == last]
    if len(tick) < n_vehicles:  # the last tick's rows are written together; take the one before
        prev = [r for r in rows if r[0] != last]
        if not prev:
            return None
        last = prev[-1][0]
        tick = [r for r in prev if r[0] == last]
    col = header.index("armed")
    return [r[col] not in ("0", "False", "false") for r in tick]


class ProcessGroup:
    """The children of one run: each logs to ``OUT/logs/<name>.log``."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.children: list[Child] = []

    def spawn(self, name: str, cmd: list[str]) -> Child:
        """Start ``cmd`` as child ``name`` (unbuffered output into its log)."""
        log = self.out / "logs" / f"{name}.log"
        fh = open(log, "wb")  # noqa: SIM115 - owned by the child
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        # a process group of its own: a terminal's Ctrl-C reaches the launcher, which stops
        # the children in order (agents land first, the SITL flies on until they have)
        proc = subprocess.Popen(
            cmd,
            stdout=fh,
            stderr=subprocess.STDOUT,
            env=env,
            preexec_fn=_die_with_parent,
            process_group=0,
        )
        fh.close()
        child = Child(name, proc, log)
        self.children.append(child)
        return child

    def stop(self, children: list[Child], grace_s: float, min_wait_s: float = 0.0) -> None:
        """SIGTERM each live child of ``children``, SIGKILL what is left after ``grace_s``."""
        for c in children:
            if c.proc.poll() is None:
                c.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for c in children:
            try:
                c.proc.wait(max(min_wait_s, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                c.proc.kill()
                c.proc.wait()


def wait_for_line(
    child: Child, match: Callable[[str], bool], timeout_s: float, poll_s: float
) -> str | None:
    """The first line of ``child``'s log that ``match``es, or None if the child ends or
    ``timeout_s`` passes first (polling the log every ``poll_s``, a condition with a bound)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and child.proc.poll() is None:
        for ln in child.log.read_text(errors="replace").splitlines():
            if match(ln):
                return ln
        time.sleep(poll_s)
    return None


def last_line(child: Child) -> str:
    """The last non-blank line of ``child``'s log ("no output" if none)."""
    txt = [ln for ln in child.log.read_text(errors="replace").splitlines() if ln.strip()]
    return txt[-1] if txt else "no output"
