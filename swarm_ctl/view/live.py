"""Live feeds of the view: a passive Zenoh subscriber and a tail of the SITL's plant log.

The subscriber declares nothing the agents wait for (no liveliness token, no state): it only
subscribes to ``swarm/<id>/agent/*/state`` (every tick) and ``swarm/<id>/agent/*/view`` (the
agents' 10 Hz reports, ``swarm_ctl.agent.view_report``). Its callbacks decode, store under
the model's lock and return (a slow callback would stall the session's receive thread).

The injected disturbance d is known only to the plant: when the run directory is on this
host, ``PlantTail`` follows ``sitl/plant.csv`` (whole lines, flushed every tick).
"""

from __future__ import annotations

import contextlib
import json
import os
import threading
from collections.abc import Sequence
from pathlib import Path

from swarm_ctl.view.model import SERIES_DT_S, ViewModel
from transports import decode


def viewer_config(
    *,
    endpoints: Sequence[str] = (),
    config_file: str | Path | None = None,
    mode: str = "peer",
):
    """Zenoh config of the viewer: connect to ``endpoints`` (the agents' listeners, or a
    router's), listen nowhere, multicast scouting off; or a JSON5 ``config_file`` as is (a
    client of the swarm's router)."""
    import zenoh

    if config_file is not None:
        return zenoh.Config.from_file(str(config_file))
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("scouting/delay", "0")
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps(list(endpoints)))
    # the agents may not be up yet (launch --view starts the viewer first): keep dialling
    conf.insert_json5("connect/exit_on_failure", "false")
    conf.insert_json5(
        "connect/retry",
        json.dumps({"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}),
    )
    conf.insert_json5("transport/link/tx/lease", "1000")
    return conf


def agent_endpoints(base_port: int, n_agents: int, host: str = "127.0.0.1",
                    proto: str = "tcp") -> list[str]:  # fmt: skip
    """The listen endpoints of a local peer swarm (agent i on ``base_port + i``; ``proto``
    "tls" for a swarm with zenoh_tls)."""
    return [f"{proto}/{host}:{base_port + i}" for i in range(n_agents)]


class ZenohFeed:
    """A Zenoh session subscribed to every agent's state and view report; ``close()`` it."""

    def __init__(self, model: ViewModel, config) -> None:
        import zenoh

        self.model = model
        self._prefix = f"swarm/{model.swarm_id}/agent/"
        self._session = zenoh.open(config)
        try:
            self._subs = [
                self._session.declare_subscriber(self._prefix + "*/state", self._on_state),
                self._session.declare_subscriber(self._prefix + "*/view", self._on_view),
            ]
        except BaseException:
            self._session.close()
            raise

    def _drop(self) -> None:
        with self.model.lock:  # callbacks of different subscribers may run concurrently
            self.model.dropped += 1

    def _agent_of(self, key: str, suffix: str) -> int | None:
        rest = key[len(self._prefix) :] if key.startswith(self._prefix) else ""
        num, _, tail = rest.partition("/")
        if tail != suffix or not num.isdigit():
            return None
        return int(num)

    def _on_state(self, sample) -> None:
        try:
            a = self._agent_of(str(sample.key_expr), "state")
            msg = decode(sample.payload.to_bytes())
            if a is None or msg is None or msg.agent_id != a:
                self._drop()
                return
            self.model.on_state(a, msg.tick, msg.t_s, msg.x_m, msg.y_m, msg.theta_rad, msg.flags)
        except Exception:  # a Zenoh receive thread must never see an exception
            self._drop()

    def _on_view(self, sample) -> None:
        try:
            a = self._agent_of(str(sample.key_expr), "view")
            msg = json.loads(sample.payload.to_bytes())
            if a is None or not isinstance(msg, dict) or "t_s" not in msg:
                self._drop()
                return
            self.model.on_aux(a, msg)
        except Exception:
            self._drop()

    def close(self) -> None:
        """Undeclare the subscribers and close the session (an open session hangs the exit)."""
        for s in self._subs:
            with contextlib.suppress(Exception):
                s.undeclare()
        with contextlib.suppress(Exception):
            self._session.close()


class PlantTail:
    """Follows ``plant.csv`` in a thread and feeds the injected disturbance (10 Hz rows)."""

    def __init__(self, model: ViewModel, path: Path, poll_s: float = 0.1) -> None:
        self.model, self.path, self.poll_s = model, Path(path), poll_s
        self._stop = threading.Event()
        self.rows_read = 0  # data rows seen (tests wait on it)
        self._every = max(1, round(SERIES_DT_S / model.dt_s))
        self._n0 = round(model.start_s / model.dt_s)  # the common start (k = 0)
        # after the run the vehicles hold and land, and the plant goes on logging: not the run
        self._n_end = self._n0 + round(model.duration_s / model.dt_s)
        self._thread = threading.Thread(target=self._run, name="view-plant-tail", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        fh, buf, cols = None, b"", None
        while not self._stop.is_set():
            if fh is None:
                try:
                    fh = open(self.path, "rb")  # noqa: SIM115 - held across polls
                except OSError:
                    self._stop.wait(self.poll_s)
                    continue
            chunk = fh.read()
            if not chunk:
                if os.stat(self.path).st_ino != os.fstat(fh.fileno()).st_ino:
                    fh.close()  # a new run replaced the file
                    fh, buf, cols = None, b"", None
                self._stop.wait(self.poll_s)  # a polling loop over a file, not a synchronisation
                continue
            buf += chunk
            *lines, buf = buf.split(b"\n")
            for ln in lines:
                cells = ln.decode(errors="replace").split(",")
                if cols is None:
                    cols = {c: i for i, c in enumerate(cells)}
                    continue
                self._row(cols, cells)
        if fh is not None:
            fh.close()

    def _row(self, cols: dict[str, int], cells: list[str]) -> None:
        self.rows_read += 1
        try:
            tick = int(cells[cols["tick"]])
            if tick < self._n0 or tick >= self._n_end or (tick - self._n0) % self._every:
                return
            t = (tick - self._n0) * self.model.dt_s
            a = int(cells[cols["vehicle"]])
            self.model.on_disturbance(
                a, t, float(cells[cols["d1_m_s"]]), float(cells[cols["d2_rad_s"]])
            )
        except (KeyError, IndexError, ValueError):
            return

    def close(self) -> None:
        """Stop the thread."""
        self._stop.set()
        self._thread.join(timeout=2.0)
