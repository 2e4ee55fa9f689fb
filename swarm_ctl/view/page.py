"""The Bokeh document of the view: one per browser session, drawn from a ``ViewModel``.

Live: a periodic callback (every ``UPDATE_MS``) streams the rows that arrived since the last
update into the plots' data sources and redraws the vehicles, the graph's edges and the
status line; nothing is reloaded. Replay: a slider (and a play button) cuts every series at
the chosen time.

Data sources carry names, so a test (or a curious user in the browser console) can read the
plotted data with ``Bokeh.documents[0].get_model_by_name("vehicles").data``:
``vehicles`` (one row per agent: x, y, angle, heading θ), ``edges`` (one row per graph edge:
status ok / stale / missing / unknown), ``trail<I>``, ``follower<I>`` (t, e_xy, d̂, weight
norms), ``dist<I>`` (the injected d), and ``status`` (one row: sim_t, rtf, text).

The status line is drawn on a canvas (a text glyph), not as an HTML div: changing a div's
text makes BokehJS lay out the whole page again, which cut the refresh rate to ~1/s on a
loaded machine (measured: 1 vs 7 updates/s).
"""

from __future__ import annotations

import html
import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, cast

from bokeh.document import Document
from bokeh.layouts import column, row
from bokeh.models import ColumnDataSource, CustomJS, Range1d
from bokeh.models.widgets import Button, Div, Slider
from bokeh.palettes import Category10_10
from bokeh.plotting import figure

from swarm_ctl.view.model import DIST_COLS, FOLLOWER_COLS, TRAIL_COLS, ViewModel

if TYPE_CHECKING:
    from bokeh.server.callbacks import PeriodicCallback

UPDATE_MS = 100  # live refresh period of the plane and the status: 10 updates/s
SERIES_MIN_S = 0.2  # the time-series plots at most every 0.2 s (5/s) ...
SERIES_PAINTS = 3  # ... and at most once per this many browser round trips

# Why the plots lag behind the plane when the browser is slow: a time-series update repaints
# four plots and is the bulk of the browser's work. Measured with a CPU-starved Chromium
# (load average ~20): 1.2 and 0.65 updates/s painted with every update carrying the series,
# 5.6 and 2.5/s with the series on every 4th. The plane (poses, trails, edges) and the
# status line stay as live as the browser can paint.

# The browser acknowledges each update once it has painted it (requestAnimationFrame, then a
# task after the paint); the server sends the next update only after that acknowledgement. A
# browser starved of CPU (a lock-step swarm saturates the cores) then gets fewer updates
# instead of an ever-growing backlog of messages that froze the page (seen under load).
ACK_JS = """
requestAnimationFrame(() => setTimeout(() => { ack.data = {seq: [status.data.seq[0]]}; }, 0));
"""
EDGE_COLOURS = {"ok": "#7f7f7f", "stale": "#ff7f0e", "missing": "#d62728", "unknown": "#c7c7c7"}
LEADER_COLOUR = "#000000"


def colour(agent: int) -> str:
    """The agent's colour (the leader black, followers Category10)."""
    return LEADER_COLOUR if agent == 0 else Category10_10[(agent - 1) % 10]


def _fig(title: str, y_label: str, **kw) -> figure:
    f = figure(title=title, height=230, width=440, x_axis_label="t (s)", y_axis_label=y_label,
               tools="pan,wheel_zoom,box_zoom,reset,save", **kw)  # fmt: skip
    f.toolbar.logo = None
    return f


class Page:
    """The widgets and data sources of one session, and how they follow the model; ``clock``
    (monotonic seconds) paces the time series by the browser's round trip."""

    def __init__(self, model: ViewModel, clock: Callable[[], float] = time.monotonic) -> None:
        self.m = model
        n = model.n
        agents = range(n + 1)
        self.trail = {a: ColumnDataSource({c: [] for c in TRAIL_COLS}, name=f"trail{a}")
                      for a in agents}  # fmt: skip
        self.fol = {a: ColumnDataSource({c: [] for c in FOLLOWER_COLS}, name=f"follower{a}")
                    for a in agents if a > 0}  # fmt: skip
        self.dist = {a: ColumnDataSource({c: [] for c in DIST_COLS}, name=f"dist{a}")
                     for a in agents if a > 0}  # fmt: skip
        self.vehicles = ColumnDataSource(self._vehicle_data(None), name="vehicles")
        self.edges = ColumnDataSource(self._edge_data(None), name="edges")
        self.cursor = {id(s): 0 for s in (*self.trail.values(), *self.fol.values(),
                                          *self.dist.values())}  # fmt: skip

        plane = figure(title="plane (x east, y north, m)", height=470, width=520,
                       match_aspect=True, x_axis_label="x (m)", y_axis_label="y (m)",
                       tools="pan,wheel_zoom,box_zoom,reset,save")  # fmt: skip
        plane.toolbar.logo = None
        for a in agents:
            plane.line("x", "y", source=self.trail[a], color=colour(a), alpha=0.6,
                       line_width=2 if a == 0 else 1.5)  # fmt: skip
        plane.segment("x0", "y0", "x1", "y1", source=self.edges, color="colour",
                      line_width="width", alpha=0.8)  # fmt: skip
        plane.scatter("x", "y", source=self.vehicles, marker="marker", angle="angle",
                      size="size", color="colour", line_color="black")  # fmt: skip
        plane.text("x", "y", text="id", source=self.vehicles, x_offset=9, y_offset=-9,
                   text_font_size="11px")  # fmt: skip

        err = _fig("consensus error |e_xy| per follower", "m")
        dd1 = _fig("disturbance d1: estimate d̂ (thin) vs injected d (wide, pale)", "m/s")
        dd2 = _fig("disturbance d2: estimate d̂ (thin) vs injected d (wide, pale)", "rad/s")
        wts = _fig(
            "learner weight norms: critic (solid), actor (dashed)", "‖W‖ (log)", y_axis_type="log"
        )
        for a in self.fol:
            c = colour(a)
            injected: dict[str, Any] = {"legend_label": "d injected"} if a == 1 else {}
            err.line("t", "e_xy", source=self.fol[a], color=c, legend_label=f"UAV{a}")
            dd1.line("t", "d1_hat", source=self.fol[a], color=c, legend_label=f"d̂ UAV{a}")
            dd1.line(
                "t",
                "d1",
                source=self.dist[a],
                color=c,
                line_width=5,
                alpha=0.25,
                **injected,
            )
            dd2.line("t", "d2_hat", source=self.fol[a], color=c, legend_label=f"d̂ UAV{a}")
            dd2.line(
                "t",
                "d2",
                source=self.dist[a],
                color=c,
                line_width=5,
                alpha=0.25,
                **injected,
            )
            wts.line("t", "wc_norm", source=self.fol[a], color=c, legend_label=f"UAV{a}")
            wts.line("t", "wa_norm", source=self.fol[a], color=c, line_dash="dashed")
        for f in (err, dd1, dd2, wts):
            f.legend.location = "top_right"
            f.legend.label_text_font_size = "9px"
            f.legend.background_fill_alpha = 0.5

        self.seq = 0  # updates sent; the browser echoes the last one it painted into ``ack``
        self.clock = clock
        self._sent_s = 0.0  # when update ``seq`` was sent
        self._rtt_s = 0.0  # the browser's last send-to-paint round trip
        self._series_s = -math.inf  # when the series were last sent
        self.status = ColumnDataSource(self._status_data(None), name="status")
        self.ack = ColumnDataSource({"seq": [-1]}, name="ack")
        self.ack.on_change("data", self._on_ack)
        bar = figure(height=34, width=1400, x_range=Range1d(start=0, end=1), y_range=Range1d(start=0, end=1), toolbar_location=None,
                     min_border=0, outline_line_color=None)  # fmt: skip
        bar.axis.visible = False
        bar.grid.visible = False
        bar.text(x=0.003, y=0.5, text="text", source=self.status, text_baseline="middle",
                 text_font_size="13px")  # fmt: skip
        header = Div(text=f"<h3 style='margin:4px 0'>swarm-ctl view — {html.escape(model.title)} "
                     f"({model.mode})</h3>", width=1000)  # fmt: skip
        legend = Div(text=self._legend_html(), width=1000)
        controls = []
        if model.mode == "replay":
            end = max(model.end_time(), model.dt_s)
            self.slider = Slider(start=0.0, end=end, value=end, step=0.05, title="t (s)",
                                 width=700, name="time")  # fmt: skip
            self.slider.on_change("value", lambda attr, old, new: self.show_until(new))
            self.play = Button(label="▶ play", width=90, name="play")
            self.play.on_click(self._toggle_play)
            controls = [row(self.play, self.slider)]
        self.layout = column(header, bar, *controls,
                             row(plane, column(row(err, wts), row(dd1, dd2))), legend)  # fmt: skip
        self._play_cb: PeriodicCallback | None = None

    # ------------------------------------------------------------------ what is drawn
    def _vehicle_data(self, t: float | None) -> dict:
        m = self.m
        out: dict[str, list[Any]] = {k: [] for k in ("id", "x", "y", "theta", "angle", "marker", "size", "colour",
                               "label", "t")}  # fmt: skip
        with m.lock:
            for a in range(m.n + 1):
                if t is None:
                    last = m.latest.get(a)
                    if last is None:
                        continue
                    x, y, th, ta = last.x, last.y, last.theta, last.t
                else:
                    s = m.trail[a]
                    i = s.count_until(t)
                    if i == 0:
                        continue
                    x, y, th, ta = (s.data[c][i - 1] for c in ("x", "y", "theta", "t"))
                out["id"].append(str(a))
                out["x"].append(x)
                out["y"].append(y)
                out["theta"].append(th)
                out["angle"].append(th - math.pi / 2)  # the triangle points up (+y) at angle 0
                out["marker"].append("star" if a == 0 else "triangle")
                out["size"].append(20 if a == 0 else 16)
                out["colour"].append(colour(a))
                out["label"].append("leader" if a == 0 else "follower")
                out["t"].append(ta)
        return out

    def _edge_data(self, t: float | None) -> dict:
        m = self.m
        pos = {int(a): (x, y) for a, x, y in zip(*(self._vehicle_data(t)[c] for c in
                                                    ("id", "x", "y")), strict=True)}  # fmt: skip
        status = m.edge_status(t)
        out: dict[str, list[Any]] = {
            k: [] for k in ("x0", "y0", "x1", "y1", "src", "dst", "status", "colour", "width")
        }
        for (j, i), st in status.items():
            if j not in pos or i not in pos:
                continue
            out["x0"].append(pos[j][0])
            out["y0"].append(pos[j][1])
            out["x1"].append(pos[i][0])
            out["y1"].append(pos[i][1])
            out["src"].append(j)
            out["dst"].append(i)
            out["status"].append(st)
            out["colour"].append(EDGE_COLOURS[st])
            out["width"].append(3 if st in ("stale", "missing") else 1.5)
        return out

    def _status_data(self, t: float | None) -> dict:
        """The status line: simulated time, RTF, missed ticks per agent, stale/missing edges."""
        m = self.m
        if t is None:
            t_now, rtf = m.sim_time(), m.rtf()
        else:
            t_now, rtf = t, math.nan
        t_txt = "waiting for the swarm…" if not math.isfinite(t_now) else f"{t_now:.2f} s"
        if t is not None:
            rtf_txt = "replay"
        else:
            rtf_txt = f"RTF {rtf:.2f}×" if math.isfinite(rtf) else "RTF –"
        missed = []
        for a in range(m.n + 1):
            mi, ho = m.missed_at(a, t)
            missed.append(f"{a}: {mi}" + (f" (holding {ho})" if ho else ""))
        st = m.edge_status(t)
        bad = [f"{j}→{i} {s}" for (j, i), s in st.items() if s in ("stale", "missing")]
        if all(s == "unknown" for s in st.values()):
            bad = ["no neighbour reports"]
        text = (f"sim time {t_txt} / {m.duration_s:g} s   ·   {rtf_txt}   ·   missed ticks "
                f"{', '.join(missed)}   ·   edges {len(st)} ({', '.join(bad) or 'all fresh'})")  # fmt: skip
        if m.mode == "live":
            text += f"   ·   msgs {m.received} state / {m.aux_received} reports"
            text += f" / {m.dropped} dropped" if m.dropped else ""
        return {"text": [text], "sim_t": [t_now], "rtf": [rtf], "seq": [self.seq]}

    @staticmethod
    def _legend_html() -> str:
        sw = "".join(
            f"<span style='color:{c}'>━</span> {k} &nbsp;" for k, c in EDGE_COLOURS.items()
        )
        return (f"<small>★ leader, ▲ followers (pointing along the heading), lines their trails; "
                f"graph edges j→i: {sw}</small>")  # fmt: skip

    # ------------------------------------------------------------------ updates
    def _on_ack(self, attr, old, new) -> None:
        """The browser painted update ``seq``: its round trip paces the time series."""
        if new["seq"][0] == self.seq:
            self._rtt_s = self.clock() - self._sent_s

    def acknowledged(self) -> bool:
        """True once the browser has painted the last update sent."""
        return self.ack.data["seq"][0] == self.seq

    def update_live(self, force: bool = False) -> None:
        """Stream what arrived since the last update; redraw vehicles, edges and status. Does
        nothing while the browser has not painted the previous update (unless ``force``)."""
        if not force and not self.acknowledged():
            return
        m = self.m
        now = self.clock()
        self.seq += 1
        self._sent_s = now
        # (half an update period of slack: the periodic callback jitters around its 100 ms)
        due = max(SERIES_MIN_S, SERIES_PAINTS * self._rtt_s) - UPDATE_MS / 2000.0
        series = force or now - self._series_s >= due
        with m.lock:
            pairs = [(self.trail[a], m.trail[a]) for a in self.trail]
            if series:
                self._series_s = now
                pairs += [*((self.fol[a], m.follower[a]) for a in self.fol),
                          *((self.dist[a], m.dist[a]) for a in self.dist)]  # fmt: skip
            new: list[tuple[ColumnDataSource, dict[str, Any]]] = []
            for src, ser in pairs:
                i0, i1 = self.cursor[id(src)], len(ser)
                if i1 > i0:
                    new.append((src, ser.rows(i0, i1)))
                    self.cursor[id(src)] = i1
        doc = self.layout.document
        if doc is not None:
            doc.hold("combine")  # one message to the browser per update, not one per source
        try:
            for src, rows in new:
                src.stream(rows)
            self.vehicles.data = self._vehicle_data(None)
            self.edges.data = self._edge_data(None)
            self.status.data = self._status_data(None)
        finally:
            if doc is not None:
                doc.unhold()

    def show_until(self, t: float) -> None:
        """Replay: every series cut at time t."""
        m = self.m
        with m.lock:
            for a, src in self.trail.items():
                src.data = m.trail[a].rows(0, m.trail[a].count_until(t))
            for a, src in self.fol.items():
                src.data = m.follower[a].rows(0, m.follower[a].count_until(t))
            for a, src in self.dist.items():
                src.data = m.dist[a].rows(0, m.dist[a].count_until(t))
        self.vehicles.data = self._vehicle_data(t)
        self.edges.data = self._edge_data(t)
        self.status.data = self._status_data(t)

    def _toggle_play(self) -> None:
        doc = cast(Document, self.layout.document)  # the page is served: it has its document
        if self._play_cb is not None:
            doc.remove_periodic_callback(self._play_cb)
            self._play_cb = None
            self.play.label = "▶ play"
            return
        if self.slider.value >= self.slider.end:
            self.slider.value = 0.0
        self.play.label = "❚❚ pause"

        def step() -> None:  # real-time playback, 10 frames/s
            v = min(self.slider.end, self.slider.value + UPDATE_MS / 1000.0)
            self.slider.value = v
            if v >= self.slider.end:
                self._toggle_play()

        self._play_cb = doc.add_periodic_callback(step, UPDATE_MS)


def app(model: ViewModel) -> Callable[[Document], None]:
    """The Bokeh application function: a ``Page`` per session, live or replay."""

    def make(doc: Document) -> None:
        page = Page(model)
        doc.title = f"swarm-ctl view — {model.title}"
        doc.add_root(page.layout)
        if model.mode == "replay":
            page.show_until(page.slider.value)
        else:
            page.update_live(force=True)
            ack = CustomJS(args={"ack": page.ack, "status": page.status}, code=ACK_JS)
            page.status.js_on_change("data", ack)
            doc.js_on_event("document_ready", ack)
            doc.add_periodic_callback(page.update_live, UPDATE_MS)

    return make
