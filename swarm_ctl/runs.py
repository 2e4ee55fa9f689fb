"""Run folders: ``runs/<scenario>/<UTC timestamp>/`` with a ``latest`` link, and a lock.

Every launched or simulated run gets a folder of its own. By default it is a new folder named
by the UTC start time (``20261215T093512Z``; ``-2``, ``-3``... if two runs start in the same
second), and ``runs/<scenario>/latest`` points at the newest. An explicit ``--out`` is used as
given. Either way the run holds an exclusive lock on ``<folder>/.lock`` (``fcntl.flock``,
released by the kernel when the process dies) for its whole life, so that two runs never
write into one folder: the second is refused at once with a one-line error.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import time
from pathlib import Path

from swarm_ctl.config import ConfigError

RUNS_ROOT = Path("runs")
LOCK_NAME = ".lock"


def utc_stamp(t: float | None = None) -> str:
    """The run folder's name for wall time ``t`` (default now): ``YYYYMMDDTHHMMSSZ``."""
    return time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(time.time() if t is None else t))


def new_run_dir(scenario: str, root: Path = RUNS_ROOT) -> Path:
    """Create and return a fresh ``root/<scenario>/<UTC timestamp>[-k]/`` (never an old one)."""
    base = root / scenario
    base.mkdir(parents=True, exist_ok=True)
    stamp = utc_stamp()
    for k in range(1, 1000):
        path = base / (stamp if k == 1 else f"{stamp}-{k}")
        try:
            path.mkdir()
        except FileExistsError:
            continue
        return path
    raise ConfigError(f"{base}: cannot make a new run folder for {stamp}")


def point_latest(run_dir: Path) -> None:
    """Make ``<run_dir's parent>/latest`` a relative symlink to ``run_dir`` (atomically)."""
    link = run_dir.parent / "latest"
    tmp = run_dir.parent / f".latest.{os.getpid()}"
    with contextlib.suppress(FileNotFoundError):
        tmp.unlink()
    try:
        tmp.symlink_to(run_dir.name, target_is_directory=True)
        os.replace(tmp, link)
    except OSError:  # a file system without symlinks: the timestamped folder is what counts
        with contextlib.suppress(OSError):
            tmp.unlink()


class RunLock:
    """An exclusive, non-blocking lock on a run folder, held until ``release()`` or exit."""

    def __init__(self, run_dir: Path) -> None:
        self.path = run_dir / LOCK_NAME
        self.fd: int | None = None

    def acquire(self) -> RunLock:
        """Take the lock or raise ConfigError naming the folder and the holder's pid."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 64).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise ConfigError(
                f"--out {self.path.parent}: another run (pid {holder}) is using this folder; "
                "choose another --out or leave it out (a new runs/<scenario>/<time>/ folder)"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self.fd = fd
        return self

    def release(self) -> None:
        """Drop the lock (the file stays: it is harmless and says who ran last)."""
        if self.fd is not None:
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = None

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def open_run_dir(out: Path | None, scenario: str, root: Path = RUNS_ROOT) -> tuple[Path, RunLock]:
    """The run's folder (``out`` or a new ``root/<scenario>/<UTC time>/``) with its lock held."""
    if out is None:
        run_dir = new_run_dir(scenario, root)
        lock = RunLock(run_dir).acquire()
        point_latest(run_dir)
        return run_dir, lock
    out.mkdir(parents=True, exist_ok=True)
    return out, RunLock(out).acquire()


__all__ = ["RunLock", "new_run_dir", "open_run_dir", "point_latest", "utc_stamp"]
