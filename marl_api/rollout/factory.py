"""The one place that turns rollout settings into a controller.

The controller catalogue (`marl_api.catalogue`: `marl-eval`, the trainer's per-iteration
evaluation, checkpoints, exports and the Ray agents) builds its rollouts here, so that a setting
means the same thing everywhere:

    rollout_controller("multiagent", problem, base_policy, cfg.rollout, terminal_cost=j_tilde)

`rollout` is a mapping or an object with the attributes `samples`, `truncation`, `max_batch`,
`significance` (each kind's own: `max_candidates` for standard rollout, `order` and `passes` for
multiagent rollout, `fallback` for autonomous rollout); a setting it lacks takes the controller's
default, and keyword `overrides` replace its values.
"""

from __future__ import annotations

from marl_api.rollout.autonomous import AutonomousRollout
from marl_api.rollout.multiagent import MultiagentRollout
from marl_api.rollout.settings import present
from marl_api.rollout.standard import StandardRollout

# kind -> (class, the settings of that kind read beside SHARED)
KINDS = {
    "standard": (StandardRollout, ("max_candidates",)),  # eq. 5
    "multiagent": (MultiagentRollout, ("order", "passes")),  # eq. 8, Section IV-B
    "autonomous": (AutonomousRollout, ("fallback",)),  # eqs. 10, 24
}
SHARED = ("samples", "truncation", "max_batch", "significance")


def rollout_controller(
    kind: str, problem, base_policy, rollout, *, terminal_cost=None, signaling_policy=None, **overrides
):
    """The `kind` rollout (`standard`, `multiagent` or `autonomous`) of `base_policy` on `problem`
    with the settings of `rollout`; `terminal_cost` J~ ends truncated trajectories;
    `signaling_policy` (autonomous only; None: the base policy itself, eq. 10)."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {list(KINDS)}, got {kind!r}")
    cls, own = KINDS[kind]
    if signaling_policy is not None and kind != "autonomous":
        raise ValueError(f"a signaling policy belongs to autonomous rollout, not to {kind!r}")
    settings = {**present(rollout, SHARED + own), **overrides}
    if kind == "autonomous":
        settings["signaling_policy"] = signaling_policy
    return cls(problem, base_policy, terminal_cost=terminal_cost, **settings)
