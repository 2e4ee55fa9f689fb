"""docs/img/formation-leader-frame.png: a 3-follower wedge behind the paper's circling leader,
world-fixed offsets (left) and offsets in the leader's frame (right), 130 s (one circle).

    python bench/formation_frame_figure.py   (about a minute; needs swarm-ctl[figures])
"""

import tomllib

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from swarm_ctl import config, fleet, report, sim
from swarm_ctl.config.parse import parse


def wedge(frame: str, seconds: float):
    """The paper's scenario with a 3-follower wedge on a tree graph, the leader at the origin
    heading east (fleet.generate), formation.frame = ``frame``."""
    with open(config.resolve("paper"), "rb") as fh:
        base = tomllib.load(fh)
    data = fleet.generate(base, 3, topology="tree", seed=0, formation="wedge")
    data["formation"]["frame"] = frame
    data["timing"]["duration_s"] = seconds
    return parse(data)


fig, axes = plt.subplots(1, 2, figsize=(11, 5.4), sharex=True, sharey=True)
for ax, frame in zip(axes, ("world", "leader"), strict=True):
    sc = wedge(frame, seconds=130.0)
    res = sim.simulate(sc)
    m = report.run_metrics(res)
    p = res.pose[:, 0]
    cols = ["k", "tab:blue", "tab:orange", "tab:green"]
    for i in range(4):
        ax.plot(
            p[:, i, 0],
            p[:, i, 1],
            color=cols[i],
            lw=0.8,
            alpha=0.6,
            label="leader" if i == 0 else f"UAV{i}",
        )
    for t in range(0, 130, 13):
        k = int(t / sc.dt_s)
        pts = p[k]
        # the wedge: leader to UAV1 and UAV2, UAV1 to UAV3 (tree edges)
        for a, b in ((0, 1), (0, 2), (1, 3)):
            ax.plot([pts[a, 0], pts[b, 0]], [pts[a, 1], pts[b, 1]], color="0.3", lw=1.0)
        for i in range(4):
            ax.plot(pts[i, 0], pts[i, 1], "o", color=cols[i], ms=4)
            ax.annotate(
                "",
                xy=(pts[i, 0] + 1.2 * np.cos(pts[i, 2]), pts[i, 1] + 1.2 * np.sin(pts[i, 2])),
                xytext=(pts[i, 0], pts[i, 1]),
                arrowprops=dict(arrowstyle="->", color=cols[i], lw=0.8),
            )
        ax.text(pts[0, 0], pts[0, 1] + 0.8, f"{t} s", fontsize=7, ha="center")
    c = m["consensus"]
    verdict = f"consensus at {c['at_s']:.1f} s" if c["reached"] else "consensus not reached"
    ax.set_title(
        f'frame = "{frame}": {verdict}'
        + (
            "\n(offsets fixed, drawn for a leader heading east)"
            if frame == "world"
            else "\n(offsets turn with the leader; slot headings φ_i)"
        ),
        fontsize=10,
    )
    ax.set_aspect("equal")
    ax.set_xlabel("x east (m)")
    ax.grid(alpha=0.3)
axes[0].set_ylabel("y north (m)")
axes[0].legend(loc="lower left", fontsize=8)
fig.suptitle(
    "A wedge behind the paper's leader flying a circle (0.5 m/s, 0.05 rad/s), tree graph (lines: its edges), every 13 s",
    fontsize=11,
)
fig.tight_layout()
fig.savefig("docs/img/formation-leader-frame.png", dpi=110)
print("ok")
