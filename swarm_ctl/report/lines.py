"""The summary's lines: the consensus verdict, separation, locked-out followers, lock-step
determinism, the CPU ceiling, uncontrolled vehicles and what was refused."""

from __future__ import annotations

import math

# the counters of a lock-step launch (metrics.json "lockstep"), any of which, when not zero,
# makes the run other than the reference simulation's
LOCKSTEP_BREAKS = (
    "tick_timeouts",
    "barrier_timeouts",
    "vehicles_dropped",
    "missing_neighbour_ticks",
    "missed_ticks",
)


def diverged(m: dict) -> bool:
    """The run diverged: its state became non-finite, or the swarm flew away (exit status 3)."""
    return m.get("diverged_at_s") is not None or m.get("flew_away_at_s") is not None


def verdict_line(m: dict) -> str:
    """The run's last line: ``consensus: reached at 22.96 s (band 5 %)`` or ``consensus: NOT
    reached (worst error 2.4 m at the end)`` (or why there is no verdict, or that it
    diverged)."""
    if m.get("diverged_at_s") is not None:
        return (
            f"consensus: NOT reached (diverged: state non-finite at t = {m['diverged_at_s']:.3f} s)"
        )
    v = m["consensus"]
    if m.get("flew_away_at_s") is not None:
        resets = sum(m.get("guard_resets") or [])
        return (
            f"consensus: NOT reached (diverged: flew away, a follower's error past "
            f"{m.get('flew_away_limit_m', 1000.0):.3g} m at t = {m['flew_away_at_s']:.2f} s; "
            f"worst error "
            f"{v['worst_pos_m']:.3g} m at the end, {resets} guard resets)"
        )
    if v["reached"]:
        line = f"consensus: reached at {v['at_s']:.2f} s (band {v['band_pct']:g} %)"
    else:
        line = f"consensus: NOT reached (worst error {v['worst_pos_m']:.2g} m at the end)"
    return line + safety_suffix(m)


def safety_suffix(m: dict) -> str:
    """'' with the separation layer off; else ``; held apart (min 1.12 m ≥ r = 1 m)`` or
    ``; NOT held apart (…)``, and, where the formation's own slots are closer than r (the
    paper's δ = 0 puts every follower on the leader), that exact consensus and the separation
    conflict."""
    sf = m.get("safety") or {}
    if not sf.get("enabled"):
        return ""
    s = m["separation"]
    r = sf["radius_m"]
    if not sf.get("applied", True):
        rel = "≥" if sf.get("held") else "<"
        return (
            f"; min separation {s['min_m']:.2f} m {rel} r = {r:g} m "
            "(the agents' logs hold no record of the separation layer)"
        )
    if sf.get("held"):
        out = f"; held apart (min {s['min_m']:.2f} m ≥ r = {r:g} m)"
    else:
        out = f"; NOT held apart (min {s['min_m']:.2f} m < r = {r:g} m)"
    slots = sf.get("slot_separation_m")
    if slots is not None and slots < r:
        out += (
            f"; the formation's slots are {slots:.2f} m apart, closer than r: "
            "exact consensus and the separation conflict"
        )
    return out


def safety_line(m: dict) -> str:
    """'' or the layer's record: ``safety: changed 12.3 % of follower ticks (1234), ‖Δu‖ mean
    0.21 max 1.9, 0 infeasible, 41 µs per tick``."""
    sf = m.get("safety") or {}
    if not sf.get("enabled") or "active_ticks" not in sf:
        return ""
    return (
        f"safety: r = {sf['radius_m']:g} m, changed {sf['active_pct']:.1f} % of follower ticks "
        f"({sf['active_ticks']}), ‖Δu‖ mean {sf['du_mean']:.3g} max {sf['du_max']:.3g}, "
        f"{sf['infeasible_ticks']} infeasible, {sf['us_per_tick']:.0f} µs per agent tick"
    )


def separation_line(m: dict) -> str:
    """``min separation 2.31 m (UAV1–UAV3 at 4.20 s), radius 1 m`` with a WARNING below it."""
    s = m["separation"]
    i, j = s["pair"]
    name = lambda a: "leader" if a == 0 else f"UAV{a}"  # noqa: E731
    line = (
        f"min separation {s['min_m']:.2f} m ({name(i)}–{name(j)} at {s['at_s']:.2f} s), "
        f"radius {s['radius_m']:g} m"
    )
    return ("WARNING: " + line + " — below the radius") if s["below_radius"] else line


LOCKOUT_FRACTION = 0.5  # a follower without fresh neighbour state this often is locked out


def lockout_line(m: dict) -> str:
    """'' or one line naming the followers that flew most ticks without any usable neighbour
    state (≥ LOCKOUT_FRACTION of their ticks), with the neighbour states dropped by reason."""
    agents = m.get("agents") or {}
    locked = []
    for aid, a in sorted(agents.items(), key=lambda kv: int(kv[0])):
        steps = a.get("steps") or 0
        if int(aid) > 0 and steps and a.get("hold_ticks", 0) >= LOCKOUT_FRACTION * steps:
            locked.append(f"UAV{aid} ({100 * a['hold_ticks'] / steps:.0f} % of ticks)")
    if not locked:
        return ""
    drops = m.get("neighbour_drops") or {}
    why = ", ".join(f"{k} {v}" for k, v in sorted(drops.items()) if v) or "none counted"
    return f"WARNING: neighbours locked out: {', '.join(locked)} held without neighbour state; dropped states: {why}"


def lockstep_line(m: dict) -> str:
    """'' (real time, or no counters) or whether a lock-step launch flew the deterministic run,
    naming what broke it."""
    c = m.get("lockstep")
    if not c or not c.get("sitl_counted"):
        return ""
    if c["deterministic"]:
        frame = c.get("frame", "unicycle")
        ref = (
            f"the run simulate --wire-float32 computes, {frame} frame"
            if c.get("reference", True)
            else f"no reference simulation models the {frame} frame"
        )
        return (
            f"lock-step: every tick answered by every vehicle with every neighbour's state ({ref})"
        )
    why = [f"{k.replace('_', ' ')} {c[k]}" for k in LOCKSTEP_BREAKS if c[k]]
    return "lock-step: NOT the reference run (" + ", ".join(why) + ")"


def cpu_ceiling_rtf(total_us: float, dt_s: float, cpus: int | None = None) -> float:
    """The RTF no lock-step run can beat when all its processes need ``total_us`` µs of CPU
    per tick of ``dt_s`` s on ``cpus`` CPUs (default: those this process may use) that never
    idle: cpus × T / CPU per tick. In real time, its inverse is the share of them busy."""
    if cpus is None:
        from swarm_common.cpus import usable_cpus

        cpus = usable_cpus()
    return cpus * dt_s * 1e6 / total_us if total_us > 0 else math.nan


def cpu_line(m: dict, cpus: int | None = None) -> str:
    """'' (no ``cpu_per_tick``: not Linux, or too short a flight) or the launch's CPU per tick
    by process kind and what it allows on this machine's ``cpus`` (default: the CPUs this
    process may use): in lock-step the RTF no schedule can beat, in real time how many of the
    CPUs a tick every T keeps busy (docs/scale.md)."""
    b = m.get("cpu_per_tick")
    dt = m.get("dt_s")
    if not b or not b.get("total_us") or not dt:
        return ""
    if cpus is None:
        from swarm_common.cpus import usable_cpus

        cpus = usable_cpus()
    per = b["processes"]
    agents = sum(v for k, v in per.items() if k.startswith("agent"))
    parts = [
        f"{name} {per[key] / 1e3:.2f}"
        for name, key in (("SITL", "sitl"), ("router", "router"))
        if key in per
    ] + [f"agents {agents / 1e3:.2f}"]
    ceiling = cpu_ceiling_rtf(b["total_us"], dt, cpus)
    head = f"cpu: {b['total_us'] / 1e3:.2f} ms per tick ({', '.join(parts)}) on {cpus} CPU(s)"
    if m.get("realtime"):
        return f"{head}: {cpus / ceiling:.2f} of them busy at 1x"
    return f"{head}: no faster than {ceiling:.2f}x"


def uncontrolled_line(m: dict) -> str:
    """'' or one line naming the vehicles that flew their autopilot's own mode (a failsafe or
    an operator took them out of OFFBOARD / GUIDED) for some ticks, with how many."""
    agents = m.get("agents") or {}
    out = []
    for aid, a in sorted(agents.items(), key=lambda kv: int(kv[0])):
        n, steps = a.get("uncontrolled_ticks") or 0, a.get("steps") or 0
        if n:
            out.append(f"UAV{aid} {n} ticks ({100 * n / max(steps, 1):.0f} %)")
    if not out:
        return ""
    return (
        "WARNING: vehicles out of velocity control (failsafe or operator; not flying the "
        f"consensus command): {', '.join(out)}"
    )


def geofence_line(m: dict) -> str:
    """'' or one line naming each vehicle whose autopilot announced a geofence breach, where
    (paper frame, m) and when, with its text and the mode its action switched to."""
    out = []
    for b in m.get("geofence_breaches") or []:
        mode = f", now {b['mode']}" if b.get("mode") else ""
        what = b.get("text")
        out.append(f"UAV{b['agent']} at ({b['x_m']:.2f}, {b['y_m']:.2f}) m, t = {b['t_s']:.2f} s "
                   f"({what}{mode})")  # fmt: skip
    return f"WARNING: geofence breached: {'; '.join(out)}" if out else ""


def geofence_breaches(agents: dict) -> list[dict]:
    """Every agent summary's geofence breaches, each with its agent id, in time order."""
    got = [{"agent": int(i), **b} for i, a in agents.items()
           for b in a.get("geofence_breaches") or []]  # fmt: skip
    return sorted(got, key=lambda b: (b["t_s"], b["agent"]))


def attacks_line(m: dict) -> str:
    """``refused: MAVLink frames sitl unsigned 12 …; neighbour states future 5000 …`` (or
    ``refused: nothing``), from a launch's attack counters."""
    r = m.get("rejected_mavlink") or {}
    parts = []
    for who in ("by_sitl", "by_agents"):
        got = {k: v for k, v in (r.get(who) or {}).items() if v}
        if got:
            name = "SITL" if who == "by_sitl" else "agents"
            parts.append(
                f"MAVLink frames at the {name}: "
                + ", ".join(f"{k} {v}" for k, v in sorted(got.items()))
            )
    drops = {k: v for k, v in (m.get("neighbour_drops") or {}).items() if v}
    if drops:
        parts.append("neighbour states: " + ", ".join(f"{k} {v}" for k, v in sorted(drops.items())))
    return "refused: " + (
        "; ".join(parts) if parts else "nothing (no rejected frame, no dropped state)"
    )


def summary_lines(m: dict) -> list[str]:
    """The metric lines of a finished run (simulated or launched), before the verdict, each
    indented by two spaces as printed."""
    out: list[str] = []
    c = m["consensus_metrics"]
    if m["diverged_at_s"] is not None:
        return [f"  DIVERGED: state non-finite at t = {m['diverged_at_s']:.3f} s"]
    out.append(
        f"  steady error {c['ss_pos_m']:.4f} m / {c['ss_ori_rad']:.4f} rad, overshoot "
        f"{c['overshoot_pct']:.1f} %, guard resets {sum(m['guard_resets'])}"
    )
    o = m["observer_metrics"]["1"]
    if math.isfinite(o["steady"]):
        out.append(
            f"  UAV1 observer: MSE {o['mse']:.4f}, steady RMS {o['steady']:.4f}, "
            f"converged {o['conv_s']:.2f} s"
        )
    else:
        out.append(
            f"  UAV1 observer: MSE {o['mse']:.4f} (the run is shorter than the 10 s "
            "after which the steady RMS is taken)"
        )
    if m.get("missed_ticks"):
        out.append(
            f"  {m['missed_ticks']} of {m['steps']} ticks not recorded (real time), left out"
        )
    f = m["formation"]
    if f["preset"] == "none":
        out.append(
            "  formation: none (δ = 0: every follower converges onto the leader, as in the paper)"
        )
    else:
        turned = ", in the leader's frame" if f.get("frame") == "leader" else ""
        out.append(
            f"  formation: {f['preset']}{turned}, {f['layers']} altitude layer(s) "
            f"{f['layer_step_m']:g} m apart"
        )
        if turned and f.get("follower_cycles"):
            out.append(
                "  WARNING: the graph has cycles among followers: formations in the leader's "
                "frame ran away on such graphs (docs/launch.md); use a tree or a chain"
            )
    ff = (
        f"; relative to the feed-forward {c['J_ff_disc']:.1f} / {c['J_ff_undisc']:.1f}"
        if "J_ff_disc" in c
        else ""
    )
    out.append(
        f"  cost (30): paper's discounted {c['J_disc']:.1f}, undiscounted {c['J_undisc']:.1f}{ff}"
    )
    lm, lc = m.get("learning_metrics") or {}, m["learning"]
    if lm:  # the reference simulation records the weights; a launched run does not
        out.append(
            f"  learning {'on' if lc['enabled'] else 'off (frozen)'}, init {lc['init']} "
            f"(actor x{lc['actor_gain_scale']:g}, critic x{lc['critic_scale']:g}); final distance"
            " to Riccati actor/critic, excess cost: "
            + ", ".join(
                f"UAV{i} {v['actor_dist']:.2f}/{v['critic_dist']:.2f}, {v['excess_cost']:.3f}"
                for i, v in lm.items()
            )
        )
    out.append("  " + separation_line(m))
    if sl := safety_line(m):
        out.append("  " + sl)
    return out
