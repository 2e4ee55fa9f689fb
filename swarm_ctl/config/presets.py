"""The ``[controller] preset`` defaults: per preset, the default of every option docs/paper.md
§2 (observer scheme) and §4 (actor–critic corrections) discusses; an option written in the
scenario overrides its preset (docs/learning.md says what each preset learns)."""

from __future__ import annotations

from typing import Any

PRESETS = ("policy_iteration", "corrected", "literal")

# Option defaults per preset (docs/paper.md §2 observer scheme, §4 actor–critic corrections).
PRESET_DEFAULTS: dict[str, dict[str, dict[str, Any]]] = {
    "corrected": {
        "controller": {"guard": True},
        "observer": {"scheme": "semi_implicit"},
        "learning": {
            "normalized_gradient": True,
            "feedforward": "neighbours",
            "features": "body",
            "probe_amplitude": [0.05, 0.05],
            "probe_decay_s": 5.0,
            "init": "riccati",
        },
    },
    # the corrected algorithm with a critic that evaluates (scale-invariant TD step) and an
    # actor that is the critic's greedy policy, from an admissible non-optimal start: filled in
    # below from "corrected"
    "policy_iteration": {},
    "literal": {
        "controller": {"guard": False},
        "observer": {"scheme": "explicit"},
        "learning": {
            "normalized_gradient": False,
            "feedforward": "off",
            "features": "global",
            "probe_amplitude": [0.0, 0.0],
            "probe_decay_s": 5.0,
            "init": "zero",
        },
    },
}

PRESET_DEFAULTS["policy_iteration"] = {
    **PRESET_DEFAULTS["corrected"],
    "learning": {
        **PRESET_DEFAULTS["corrected"]["learning"],
        "init": "own_value",
        "actor_gain_scale": 0.3,
        "actor": "greedy",
        "critic_eps": 1e-4,
    },
}
