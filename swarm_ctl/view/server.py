"""The view's web server: a Bokeh server on 127.0.0.1, BokehJS served from the bokeh wheel.

No CDN and nothing fetched from the internet: the page loads ``/static/js/bokeh*.js`` from
this server (``resources="server"``). The socket is bound before the URL is printed, so
``--view-port 0`` (an OS-chosen port) prints the real port.
"""

from __future__ import annotations

import asyncio
import sys
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING

from swarm_ctl.view.model import ViewModel

if TYPE_CHECKING:
    from bokeh.resources import Component
    from tornado.ioloop import IOLoop

HOST = "127.0.0.1"
# BokehJS bundles the page loads: the core and the widgets (slider, button, divs). A Bokeh
# server page loads every bundle by default (also the 1.8 MB MathJax one, the tables and the
# WebGL ones), which a CPU-starved browser spends seconds parsing.
COMPONENTS: list[Component] = ["bokeh", "bokeh-widgets"]


def _tornado_app(applications: dict, origins: list[str]):
    """A BokehTornado that always serves BokehJS itself (whatever ``BOKEH_RESOURCES`` says:
    never a CDN) and only the bundles in COMPONENTS."""
    from urllib.parse import urljoin

    from bokeh.resources import Resources
    from bokeh.server.tornado import BokehTornado
    from bokeh.server.views.static_handler import StaticHandler

    class OfflineBokehTornado(BokehTornado):
        def resources(self, absolute_url: str | bool | None = None) -> Resources:
            if absolute_url is True:
                absolute_url = self._absolute_url
            root = urljoin(absolute_url or "/", self._prefix)
            return Resources(mode="server", root_url=root, components=list(COMPONENTS),
                             path_versioner=StaticHandler.append_version)  # fmt: skip

    return OfflineBokehTornado(applications, extra_websocket_origins=origins, use_index=False)


class ViewServer:
    """A Bokeh server for one model; ``run()`` blocks, ``start()`` runs it in a thread."""

    def __init__(self, model: ViewModel, port: int = 0) -> None:
        from bokeh.server.util import bind_sockets

        self.model = model
        self._sockets, self.port = bind_sockets(HOST, port)
        self.url = f"http://{HOST}:{self.port}/"
        self._loop: IOLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()

    def run(self, on_ready: Callable[[str], None] | None = None) -> None:
        """Serve until ``stop()`` (or KeyboardInterrupt); ``on_ready(url)`` once listening."""
        from bokeh.application import Application
        from bokeh.application.handlers.function import FunctionHandler
        from bokeh.server.server import BaseServer
        from tornado.httpserver import HTTPServer
        from tornado.ioloop import IOLoop

        from swarm_ctl.view.page import app

        asyncio.set_event_loop(asyncio.new_event_loop())
        loop = IOLoop.current()
        origins = [f"{HOST}:{self.port}", f"localhost:{self.port}"]
        tapp = _tornado_app({"/": Application(FunctionHandler(app(self.model)))}, origins)
        http = HTTPServer(tapp, xheaders=False)
        http.add_sockets(self._sockets)
        server = BaseServer(loop, tapp, http)
        server.start()
        self._loop, self._server = loop, server
        self._ready.set()
        if on_ready is not None:
            loop.add_callback(on_ready, self.url)
        try:
            loop.start()
        finally:
            server.stop()
            server.unlisten()
            loop.close(all_fds=False)

    def start(self) -> str:
        """Serve in a daemon thread; returns the URL once the server accepts connections."""
        self._thread = threading.Thread(target=self.run, name="view-server", daemon=True)
        self._thread.start()
        if not self._ready.wait(30.0):
            raise RuntimeError("view server did not start within 30 s")
        return self.url

    def stop_from_signal(self) -> None:
        """Stop the server from a signal handler (the loop exits, ``run()`` returns)."""
        if self._loop is not None:
            self._loop.add_callback_from_signal(self._loop.stop)

    def stop(self) -> None:
        """Stop the server (from any thread)."""
        if self._loop is not None:
            self._loop.add_callback(self._loop.stop)
        if self._thread is not None:
            self._thread.join(timeout=5.0)


def announce(url: str) -> None:
    """Print the URL on its own line (the launcher and users look for ``view: <url>``)."""
    print(f"view: {url}", flush=True)
    sys.stdout.flush()
