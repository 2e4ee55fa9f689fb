"""From a scenario to the controller: the followers' ``ControllerParams`` and initial weights
(shared by the reference simulation and the agent process)."""

from __future__ import annotations

from typing import cast

import numpy as np

from swarm_common.schema import ConfigError
from swarm_ctl.config.model import Scenario
from swarm_ctl.core.controller import ControllerParams
from swarm_ctl.core.learning import initial_policy


def controller_params(sc: Scenario, wire_float32: bool | None = None) -> ControllerParams:
    """The followers' ControllerParams for a scenario (shared with the agent process)."""
    lc = sc.learning
    return ControllerParams(
        dt_s=sc.dt_s,
        observer=sc.observer,
        learner=sc.learner_params(),
        compensate=sc.compensate,
        applied=lc.applied,
        feedforward=lc.feedforward,
        leader_command=cast(tuple[float, float], tuple(sc.leader_command)),
        learn=lc.learn,
        probe_amplitude=lc.probe_amplitude,
        probe_decay_s=lc.probe_decay_s,
        command_float32=sc.wire_float32 if wire_float32 is None else wire_float32,
        guard=sc.guard,
        u_max=(sc.vehicle.limits.max_speed_m_s, sc.vehicle.limits.max_yaw_rate_rad_s),
        kanayama_gains=sc.kanayama_gains,
    )


def initial_weights(
    sc: Scenario, ids: np.ndarray, theta0: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Initial (w_c (N, 6), w_a (N, 3, 2)) for followers ``ids`` with initial headings theta0,
    from ``[learning] init``, ``actor_gain_scale`` and ``critic_scale`` (learning.initial_policy).
    """
    lc = sc.learning
    gain = sc.graph.gain[ids - 1]
    v0, w0 = sc.leader_command
    try:
        return initial_policy(
            lc.init,
            gain,
            v0,
            w0,
            theta0,
            sc.learner_params(),
            sc.dt_s,
            lc.actor_gain_scale,
            lc.critic_scale,
        )
    except ValueError as exc:
        raise ConfigError(
            f"{sc.source}: learning.actor_gain_scale = {lc.actor_gain_scale!r} with "
            f'init = "{lc.init}": {exc}'
        ) from None
