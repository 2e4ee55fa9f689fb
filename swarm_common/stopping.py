"""Stop a process on SIGTERM / SIGINT within a bound, whatever its main thread is doing.

Python runs a signal handler in the main thread, between two bytecodes: a main thread inside a
long C or Rust call runs it only when that call returns (``zenoh.open`` dialling a router that
died with the launcher keeps going for its connect timeout, 60 s in a launched swarm). So
``StopOnSignal`` also watches the signals from a daemon thread, woken at once through
``signal.set_wakeup_fd`` (the interpreter's C-level handler writes the signal number to a pipe
when the signal arrives). That thread runs the stop callbacks straight away (the agent's stop
event, the vehicle link's ``stop_waiting``); if the process is still alive ``deadline_s`` after
the first signal, it prints one line naming where the main thread is stuck and ends the
process with status 128 + the signal number (docs/shutdown.md).

The Python-level handler takes no lock (see ``_on_signal``); so do not replace the wake-up
descriptor (``signal.set_wakeup_fd``) after ``install()``: it is how the signal is seen.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable
from typing import cast

STOP_DEADLINE_S = 30.0  # the launcher's grace for its agents after a SIGTERM (land_and_stop)


class StopOnSignal:
    """SIGTERM / SIGINT handling with a deadline; ``event`` is set by the first signal.

    ``name`` prefixes the line printed when the deadline passes ("agent 2"). ``deadline_s``:
    seconds, or a function giving them, asked again when they are up (the agent allows less
    while it has no vehicle to land). Install once per process, from the main thread
    (``set_wakeup_fd`` requires it)."""

    def __init__(
        self,
        name: str,
        deadline_s: float | Callable[[], float] = STOP_DEADLINE_S,
        signals: Iterable[signal.Signals] = (signal.SIGTERM, signal.SIGINT),
    ) -> None:
        if not callable(deadline_s) and not deadline_s > 0:
            raise ValueError(f"deadline_s = {deadline_s!r}: expected > 0")
        self.name = name
        self._deadline = deadline_s if callable(deadline_s) else lambda: float(deadline_s)
        self.signals = tuple(signals)
        self.event = threading.Event()
        self.signum: int | None = None
        self._callbacks: list[Callable[[], None]] = []  # list.pop is atomic: each runs once

    def install(self) -> StopOnSignal:
        """Install the handlers, the wake-up pipe and the watching thread."""
        r, w = os.pipe()
        os.set_blocking(w, False)  # set_wakeup_fd needs a non-blocking descriptor
        for s in self.signals:
            signal.signal(s, self._on_signal)
        signal.set_wakeup_fd(w, warn_on_full_buffer=False)
        threading.Thread(target=self._watch, args=(r,), name="stop-watch", daemon=True).start()
        return self

    def on_stop(self, fn: Callable[[], None]) -> None:
        """Call ``fn()`` when the first signal arrives (from the watching thread), or at once
        if it already has. ``fn`` must be quick and thread-safe (set an event, write a pipe)."""
        self._callbacks.append(fn)
        if self.event.is_set():
            self._run_callbacks()

    def _on_signal(self, signum: int, _frame: object) -> None:
        # Runs in the main thread when it gets to it, between any two bytecodes; it only
        # replaces the default action (death): the watching thread does the work. No lock
        # here: Event.set() from a handler that interrupted Event.wait() of the same event in
        # its own thread deadlocks on the event's lock (the Zenoh router did that, 1 run in 60).
        pass

    def _stop(self, signum: int) -> None:
        if self.signum is None:
            self.signum = signum
        self.event.set()
        self._run_callbacks()

    def _run_callbacks(self) -> None:
        while True:
            try:
                fn = self._callbacks.pop(0)
            except IndexError:
                return
            with contextlib.suppress(Exception):  # e.g. a link already closed
                fn()

    def _watch(self, r: int) -> None:
        while not self.event.is_set():
            try:
                data = os.read(r, 64)
            except OSError:
                return
            got = [s for s in data if s in self.signals]
            if got:
                self._stop(got[0])
        # the deadline: nothing to wait on but the clock (a clean exit ends this thread too)
        t0, deadline_s = time.monotonic(), STOP_DEADLINE_S
        while True:
            with contextlib.suppress(Exception):  # a deadline function that fails: the last
                deadline_s = float(self._deadline())
            left = t0 + deadline_s - time.monotonic()
            if left <= 0:
                break
            time.sleep(left)
        main_ident = cast(int, threading.main_thread().ident)  # the main thread has started
        frame = sys._current_frames().get(main_ident)
        where = "the interpreter's exit"
        if frame is not None:
            calls = traceback.extract_stack(frame)[-3:]
            where = " <- ".join(f"{c.name} ({os.path.basename(c.filename)}:{c.lineno})"
                                for c in reversed(calls))  # fmt: skip
        sig = signal.Signals(self.signum).name if self.signum else "a signal"
        with contextlib.suppress(OSError):
            os.write(2, f"{self.name}: still running {deadline_s:g} s after {sig}, "
                        f"stuck in {where}; exiting\n".encode())  # fmt: skip
        os._exit(128 + (self.signum or signal.SIGTERM))


def exit_process(code: int) -> None:
    """End this process with ``code`` without the interpreter's finalization, once its own
    work is closed: every Zenoh transport still open is closed, stdout and stderr are
    flushed, then ``os._exit``. A process that has had Zenoh sessions must not run the
    finalization: one of Zenoh's native threads calling back into Python during it (a
    liveliness change, e.g. after its router died) is ended by the interpreter with
    ``pthread_exit``, whose forced unwind through Rust frames aborts the process ("FATAL:
    exception not rethrown", exit -6; seen in a client whose router was killed). Processes
    that never imported zenoh exit normally (``sys.exit``)."""
    if "zenoh" not in sys.modules:
        sys.exit(code)
    zt = sys.modules.get("transports.zenoh_transport")
    if zt is not None:
        with contextlib.suppress(Exception):
            zt.close_all()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(code)


__all__ = ["STOP_DEADLINE_S", "StopOnSignal", "exit_process"]
