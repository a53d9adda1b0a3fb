"""The controller catalogue: every controller by name, with one naming for `marl-eval` (a problem,
`checkpoint=`, `export=`), checkpoints (`marl_api.training.load`), exports
(`marl_api.backends.exported`), the trainer's per-iteration evaluation (`marl_api.training.assess`),
the Ray agents and `marl_api.load`.

A `Catalogue` holds the policies of a problem, or of a trained run after iteration k:

- `heuristic`: the problem's heuristic mu^0;
- `base`: the base policy mu^k of the run (for a problem alone, the heuristic);
- `policy`: the trained network mu^{k+1} (the heuristic when the run kept it, its network being no
  better; None for a problem alone);
- `value`: J~_k, the value network as the cost-to-go `x -> float[*batch]` (0 at terminal states),
  or None; `terminal_cost`: J~_k when the run ends its truncated rollouts with it, else None;

and builds its controllers by name (`NAMES`), each called `controller(x, generator=None)`
(`marl_api.policies.Policy`):

| name | controller |
|---|---|
| `heuristic`, `base`, `policy` | the policy itself |
| `<p>_standard` | standard rollout of the policy `<p>` (eq. 5) |
| `<p>_multiagent` | multiagent rollout of `<p>` (eq. 8), with `rollout.order` and `rollout.passes` |
| `<p>_multiagent_ordered` | multiagent rollout of `<p>`, the next agent the one that gains most (Section II-E) |
| `autonomous` | autonomous rollout of the base with the trained policy as signaling policy (eq. 24) |
| `autonomous_base` | autonomous rollout of the base with the base as its own signaling policy (eq. 10) |
| `random` | uniform controls over U^l(x), seeded with the evaluation's seed |
| `optimal` | an optimal policy by exact DP on the states reachable from the evaluation's (small problems) |

The rollouts take the catalogue's rollout settings (`marl_api.rollout.factory`). J~_k, fitted to the
cost of mu^k, is the terminal cost of the rollouts whose base policy is mu^k (`base_*`, `autonomous`,
`autonomous_base`, and `heuristic_*` while mu^k is the heuristic); the others have none.

The names of earlier versions are refused, each naming the one it is now (`RENAMED`), and so are
the names of metrics entries read back (`renamed_metrics`).
"""

from __future__ import annotations

from collections.abc import Sequence

from marl_api.exact import optimal_policy
from marl_api.policies import RandomControls, as_controller
from marl_api.rollout.factory import rollout_controller
from marl_api.rollout.settings import check_rollout, check_rollout_for
from marl_api.validation import ConfigError

# The policies of a catalogue, each also a controller by its name, and what each is, in words.
POLICIES = ("heuristic", "base", "policy")
ROLES = {
    "heuristic": "the heuristic mu^0",
    "base": "the base policy (mu^k of a run, the heuristic of a problem alone)",
    "policy": "the trained policy mu^{k+1}",
}
# suffix -> (rollout kind, overrides of the rollout settings): the rollouts `<p>_<suffix>` of each policy.
SUFFIXES = {
    "standard": ("standard", {}),
    "multiagent": ("multiagent", {}),
    "multiagent_ordered": ("multiagent", {"order": "optimized"}),
}
# name -> (rollout kind, the policy it rolls out, its signaling policy or None, overrides).
ROLLOUTS = {
    **{f"{p}_{suffix}": (kind, p, None, overrides) for p in POLICIES for suffix, (kind, overrides) in SUFFIXES.items()},
    "autonomous": ("autonomous", "base", "policy", {}),
    "autonomous_base": ("autonomous", "base", None, {}),
}
NAMES = (
    "random",
    *(name for p in POLICIES for name in (p, *(f"{p}_{suffix}" for suffix in SUFFIXES))),
    "autonomous",
    "autonomous_base",
    "optimal",
)
# The controllers of the trained policy mu^{k+1}, which a problem alone has not.
NEEDS_POLICY = ("policy", *(name for name, (_, p, signaling, _) in ROLLOUTS.items() if "policy" in (p, signaling)))
SCHEME = (
    "heuristic (mu^0), base (mu^k), policy (mu^{k+1}); <p>_standard, <p>_multiagent, <p>_multiagent_ordered "
    "their rollouts; autonomous, autonomous_base; random, optimal"
)

# The names of earlier versions -> the names now, by the kind of catalogue they were given to
# (None: any kind). Before, a problem alone served `multiagent`, `standard`, `multiagent_ordered`
# and `autonomous` (of its base, the heuristic; `autonomous` with the base as signaling policy); a
# checkpoint `base` (mu^0!), `multiagent` (of mu^0), `trained_base` (mu^k) and
# `trained_base_multiagent`; an export `signaling` (mu^{k+1}); the trainer's metrics `multiagent`
# (of mu^k). `base` of a checkpoint, once mu^0, is now mu^k: that name cannot be refused.
RENAMED = {
    "multiagent": {"checkpoint": "heuristic_multiagent", None: "base_multiagent"},
    "standard": {None: "base_standard"},
    "multiagent_ordered": {None: "base_multiagent_ordered"},
    "trained_base": {None: "base"},
    "trained_base_multiagent": {None: "base_multiagent"},
    "signaling": {None: "policy"},
    "autonomous": {"problem": "autonomous_base"},
}
# (name, kind) -> what the refusal of that name of an earlier version adds.
NOTES = {("autonomous", "problem"): "'autonomous' signals with a trained policy mu^{k+1}: give checkpoint= or export="}
# The names of the trainer's metrics (`eval`) that earlier versions wrote otherwise.
METRICS_RENAMED = ("multiagent",)
# Kinds of catalogue: a problem alone, a checkpoint, an export, the trainer's iteration.
KINDS = ("problem", "checkpoint", "export", "iteration")


def describe(name: str) -> str:
    """What the controller `name` of `NAMES` is, in words."""
    if name in ROLES:
        return ROLES[name]
    if name not in ROLLOUTS:
        return {"random": "uniform random controls", "optimal": "an optimal policy by exact DP"}[name]
    kind, rolled, signaling, overrides = ROLLOUTS[name]
    order = ", the agents in the optimized order" if overrides else ""
    signal = ""
    if kind == "autonomous" and signaling:
        signal = f" with {ROLES[signaling]} as signaling policy"
    elif kind == "autonomous":
        signal = " with the base as its own signaling policy"
    return f"{kind} rollout of {ROLES[rolled]}{order}{signal}"


def renamed(name: str, kind: str) -> str | None:
    """The name now of `name`, a name of an earlier version in a catalogue of `kind`; None when
    `name` is not one."""
    names = RENAMED.get(name, {})
    return names.get(kind, names.get(None))


def check_names(names: Sequence[str], kind: str = "problem", key: str = "controllers") -> None:
    """`ConfigError` naming the key `key` unless `names` is a non-empty list of distinct names that
    a catalogue of `kind` builds: a name of an earlier version is refused naming the one it is now,
    an unknown one listing the names, and on a problem alone (`kind="problem"`) a controller of the
    trained policy saying where one comes from. Run before any work."""
    if len(names) == 0:
        raise ConfigError(f"{key} is empty: name at least one controller")
    for i, name in enumerate(names):
        if name in list(names)[:i]:
            raise ConfigError(f"{key} names {name!r} twice")
        new = renamed(name, kind)
        if new is not None:
            note = f"; {NOTES[name, kind]}" if (name, kind) in NOTES else ""
            raise ConfigError(f"{key}: {name!r} is now {new!r}, {describe(new)}{note} (the names: {SCHEME})")
        if name not in NAMES:
            raise ConfigError(f"{key}: unknown controller {name!r}; known controllers are {list(NAMES)}")
        if kind == "problem" and name in NEEDS_POLICY:
            raise ConfigError(
                f"{key}: {name!r} needs a trained policy mu^{{k+1}}, which a problem alone has not: "
                f"give checkpoint=<run> or export=<folder>"
            )


def renamed_metrics(entry):
    """A trainer's metrics entry (a line of `metrics.jsonl`, an entry of a checkpoint's `metrics`)
    with the controller names of this version: a run of an earlier version named multiagent
    rollout of mu^k `multiagent` (`eval.multiagent`, `eval.autonomous.paired_diff_vs_multiagent`).
    An entry that is not a dict with an `eval` dict is returned as it is."""
    if not isinstance(entry, dict) or not isinstance(entry.get("eval"), dict):
        return entry
    names = {old: renamed(old, "iteration") for old in METRICS_RENAMED}
    keys = {f"paired_diff_vs_{old}": f"paired_diff_vs_{new}" for old, new in names.items()}
    evaluation = {}
    for name, result in entry["eval"].items():
        if isinstance(result, dict):
            result = {keys.get(field, field): value for field, value in result.items()}
        evaluation[names.get(name, name)] = result
    return {**entry, "eval": evaluation}


class Catalogue:
    """The policies of a problem or of a trained run, and its controllers by name (the module's
    table). `rollout`: the rollout settings, a mapping or an object with their attributes (None:
    each controller's defaults); `heuristic`: mu^0 (None: `problem.base_policy()`); `base`: mu^k
    (None, or the heuristic itself: the heuristic); `policy`: mu^{k+1} (None: a problem alone);
    `value`, `terminal_cost`: J~_k and whether the rollouts of mu^k end with it; `kind`: one of
    `KINDS` (None: `problem` without a policy, else `iteration`), which says how the names of
    earlier versions are refused; `iteration`: k; `source`: where it came from (the checkpoint or
    export and the rollout settings used, as `marl-eval` records them in `eval.json`), or None."""

    def __init__(
        self,
        problem,
        rollout=None,
        *,
        heuristic=None,
        base=None,
        policy=None,
        value=None,
        terminal_cost=None,
        kind: str | None = None,
        iteration: int | None = None,
        source: dict | None = None,
    ):
        kind = kind or ("problem" if policy is None else "iteration")
        if kind not in KINDS or (kind == "problem") != (policy is None):
            raise ValueError(f"kind must be one of {KINDS}, 'problem' exactly when there is no policy, got {kind!r}")
        self.problem, self.kind, self.iteration, self.source = problem, kind, iteration, source
        self.rollout = {} if rollout is None else rollout
        heuristic = problem.base_policy() if heuristic is None else heuristic
        self.heuristic = as_controller(heuristic)
        self.base = self.heuristic if base is None or base is heuristic else as_controller(base)
        self.policy = None if policy is None else as_controller(policy)
        self.value, self.terminal_cost = value, terminal_cost

    @property
    def names(self) -> tuple[str, ...]:
        """The names of the controllers this catalogue builds, in `NAMES`' order."""
        return tuple(name for name in NAMES if self.policy is not None or name not in NEEDS_POLICY)

    def controllers(self, names: Sequence[str], initial_states=None, seed: int = 0) -> dict:
        """`{name: controller}` in the order of `names`, once every name is checked
        (`check_names`) and, when one is a rollout, the rollout settings (`check_rollout`,
        `check_rollout_for`); a controller that cannot be built is a `ConfigError` naming it.
        `initial_states`: the states the controllers will be evaluated from, which `optimal` solves
        the problem on (it is built last, after every cheaper refusal); `seed` seeds `random`."""
        check_names(names, self.kind)
        if any(name in ROLLOUTS for name in names):
            check_rollout(self.rollout)
            check_rollout_for(self.problem, self.rollout)
        built = {}
        for name in sorted(names, key=lambda n: n == "optimal"):
            try:
                built[name] = self._build(name, initial_states, seed)
            except ConfigError:
                raise
            except ValueError as err:
                raise ConfigError(f"controller {name!r}: {err}") from err
        return {name: built[name] for name in names}

    def controller(self, name: str, initial_states=None, seed: int = 0):
        """The controller `name` (`controllers`)."""
        return self.controllers([name], initial_states, seed)[name]

    def __getitem__(self, name: str):
        """`catalogue[name]`: the controller `name`, built anew (`controller`)."""
        return self.controller(name)

    def _build(self, name: str, initial_states, seed: int):
        if name in POLICIES:
            return getattr(self, name)
        if name == "random":
            return RandomControls(self.problem, seed)
        if name == "optimal":
            if initial_states is None:
                raise ValueError("optimal solves the problem on the states reachable from initial_states: give them")
            return optimal_policy(self.problem, initial_states)
        kind, rolled, signaling, overrides = ROLLOUTS[name]
        of_base = rolled == "base" or (rolled == "heuristic" and self.base is self.heuristic)
        return rollout_controller(
            kind,
            self.problem,
            getattr(self, rolled),
            self.rollout,
            terminal_cost=self.terminal_cost if of_base else None,
            signaling_policy=None if signaling is None else getattr(self, signaling),
            **overrides,
        )

    def __repr__(self) -> str:
        at = "" if self.iteration is None else f", iteration={self.iteration}"
        return f"Catalogue({self.problem!r}, kind={self.kind!r}{at}, names={list(self.names)})"
