"""Paired evaluation of controllers.

Every controller starts from the same initial states and meets the same disturbance stream: the
disturbance of episode e at stage t is a pure function of (seed, e, t). All episodes of a
controller advance together in one batch; an episode leaves the batch when it terminates or when
`max_steps` stages have passed. Paired differences to a reference controller then have far
smaller intervals than the difference of two independent means.

A backend (`marl_api.backends`) may run each controller's episodes in chunks of
`backend.chunk_size`: an episode's disturbances depend on its index, and a rollout controller's
seed at stage t is the t-th draw of a generator seeded with `seed` in every chunk, so the costs are
the same however the episodes are chunked. The initial states may come in batches
(`InitialStates`): each is played and let go before the next is drawn, so memory follows the
batch, not the number of episodes.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import torch
from scipy import stats

from marl_api import devices, streams
from marl_api.episodes import play
from marl_api.backends import LocalBackend, chunk_bounds
from marl_api import validation
from marl_api.policies import as_controller


@dataclass
class PairedDifference:
    vs: str
    mean: float
    ci95: tuple[float, float]


@dataclass
class ControllerResult:
    costs: torch.Tensor  # float64[N]: the (discounted) cost of each episode
    finished: torch.Tensor  # bool[N]: which episodes reached a terminal state
    q_factors_per_decision: float
    agent_steps_per_decision: float
    ms_per_decision: float  # controller time / decisions (amortised over the batch)
    paired_diff: PairedDifference | None = None
    finished_diff: PairedDifference | None = None  # the paired difference of `finished` to the reference's
    first_episode: torch.Tensor | None = None  # [T + 1, *state_shape]: episode 0's states, from the first to the last

    @property
    def terminated(self) -> float:
        """The fraction of episodes that reached a terminal state."""
        return float(self.finished.double().mean())

    @property
    def mean(self) -> float:
        return float(self.costs.mean())

    @property
    def ci95(self) -> tuple[float, float]:
        return interval95(self.costs)

    def to_json(self) -> dict:
        """The eval.json entry; an interval that needs two episodes is null with one."""
        out = {
            "mean_cost": self.mean,
            "ci95": _finite(self.ci95),
            "terminated": self.terminated,
            "q_factors_per_decision": self.q_factors_per_decision,
            "agent_steps_per_decision": self.agent_steps_per_decision,
            "ms_per_decision": self.ms_per_decision,
        }
        if self.paired_diff is not None:
            d = self.paired_diff
            out["paired_diff"] = {"vs": d.vs, "mean": d.mean, "ci95": _finite(d.ci95)}
        if self.finished_diff is not None:
            d = self.finished_diff
            out["finished_diff"] = {"vs": d.vs, "mean": d.mean, "ci95": _finite(d.ci95)}
        return out


class EvaluationReport(dict):
    """`{controller name: ControllerResult}`, with the settings that produced it."""

    def __init__(self, results: dict, episodes: int, seed: int, max_steps: int, reference: str):
        super().__init__(results)
        self.episodes, self.seed, self.max_steps, self.reference = episodes, seed, max_steps, reference

    def to_json(self, problem_config: dict | None = None) -> dict:
        return {
            "problem": problem_config or {},
            "episodes": self.episodes,
            "seed": self.seed,
            "max_steps": self.max_steps,
            "controllers": {k: v.to_json() for k, v in self.items()},
        }

    def table(self) -> str:
        head = (
            f"{'controller':<20} {'mean cost':>10} {'95% interval':>22} {'vs ' + self.reference:>28} "
            f"{'terminated':>10} {'Q/decision':>10} {'ms/decision':>11}"
        )
        rows = [head, "-" * len(head)]
        for name, r in self.items():
            lo, hi = r.ci95
            d = r.paired_diff
            diff = "" if d is None or name == self.reference else f"{d.mean:+.3f} [{d.ci95[0]:+.3f}, {d.ci95[1]:+.3f}]"
            rows.append(
                f"{name:<20} {r.mean:>10.3f} {f'[{lo:.3f}, {hi:.3f}]':>22} {diff:>28} "
                f"{r.terminated:>10.3f} {r.q_factors_per_decision:>10.1f} {r.ms_per_decision:>11.3f}"
            )
        return "\n".join(rows)


def _finite(interval: tuple[float, float]) -> list[float] | None:
    return None if any(math.isnan(v) for v in interval) else list(interval)


def interval95(values: torch.Tensor) -> tuple[float, float]:
    """Student-t 95% interval of the mean of `values` (nan with fewer than two values)."""
    n = len(values)
    mean = float(values.mean())
    if n < 2:
        return (math.nan, math.nan)
    half = float(stats.t.ppf(0.975, n - 1)) * float(values.std()) / math.sqrt(n)
    return (mean - half, mean + half)


def clearly_better(result, than, discount: float) -> bool:
    """Whether `result` is clearly better than `than` on the same episodes (`ControllerResult`s, paired):
    without discount, when it finishes clearly more of them (the 95% interval of the paired
    difference in episodes finished above 0; clearly fewer: not better, whatever its capped cost);
    otherwise, when its paired cost difference's 95% interval lies below 0."""
    if discount == 1:
        low, high = interval95(result.finished.double() - than.finished.double())
        if low > 0:
            return True
        if high < 0:
            return False
    return interval95(result.costs - than.costs)[1] < 0


MAX_BATCH = 1 << 16  # initial states `InitialStates` draws, and `evaluate` holds, at once


@dataclass(frozen=True)
class InitialStates:
    """The initial states of `episodes` episodes drawn with `seed`, iterated in batches of at most
    `max_batch`: one draw `problem.sample_initial(episodes, generator)` when `episodes <=
    max_batch` (the states of a single draw, as ever), else draws of `max_batch` states in turn
    from the same generator, the last one the rest. Each iteration draws them again, the same."""

    problem: object
    episodes: int
    seed: int
    max_batch: int = MAX_BATCH

    def __post_init__(self):
        validation.positive_int("max_batch", self.max_batch)

    def __iter__(self):
        generator = torch.Generator().manual_seed(self.seed)
        for start in range(0, self.episodes, self.max_batch):
            yield self.problem.sample_initial(min(self.max_batch, self.episodes - start), generator)


def evaluate(
    problem,
    controllers: dict,
    initial_states: torch.Tensor | InitialStates,
    max_steps: int = 200,
    seed: int = 0,
    reference: str | None = None,
    backend=None,
    progress=None,
) -> EvaluationReport:
    """Run each controller (`controller(x, generator) -> u`, `marl_api.policies.Policy`: a policy, a
    rollout controller; a policy of one's own may take the states alone, `as_controller`) on the
    same episodes; report costs, intervals and paired differences to `reference` (default: "base"
    when present, else the first controller). `initial_states`: a tensor, or `InitialStates`, whose
    batches are played one after another, episode numbers running on (the costs are those of its
    states in one tensor). `progress(iterable, desc)`: a bar over the chunks (a controller each,
    in-process), one a batch."""
    if not controllers:
        raise ValueError("controllers is empty: give at least one")
    if max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")
    reference = reference or ("base" if "base" in controllers else next(iter(controllers)))
    if reference not in controllers:
        raise ValueError(f"reference {reference!r} is not one of the controllers {list(controllers)}")
    controllers = {name: as_controller(controller) for name, controller in controllers.items()}
    batches = initial_states if isinstance(initial_states, InitialStates) else [initial_states]
    backend = backend or LocalBackend()
    blocks, episodes = {name: [] for name in controllers}, 0
    for batch in batches:
        batch = checked_states(problem, batch)
        shared = {
            "problem": problem,
            "controllers": controllers,
            "initial_states": batch,
            "first": episodes,
            "max_steps": max_steps,
            "seed": seed,
        }
        chunks = [
            (name, episodes + a, episodes + b)
            for name in controllers
            for a, b in chunk_bounds(len(batch), backend.chunk_size)
        ]
        for (name, _, _), block in zip(chunks, backend.map(episodes_chunk, shared, chunks, progress, desc="eval")):
            blocks[name].append(block)
        episodes += len(batch)
    if episodes == 0:
        raise ValueError("initial_states is empty: give at least one state")
    return paired_report({name: combine(blocks[name]) for name in controllers}, episodes, seed, max_steps, reference)


def paired_report(results: dict, episodes: int, seed: int, max_steps: int, reference: str) -> EvaluationReport:
    """The report of `results` (each controller's on the same episodes), every result's paired
    differences to `reference`'s set: of the costs, and of the episodes finished (1 an episode
    that this one finished and the reference did not, -1 the other way round)."""
    base = results[reference]
    for r in results.values():
        diff = r.costs - base.costs
        r.paired_diff = PairedDifference(reference, float(diff.mean()), interval95(diff))
        more = r.finished.double() - base.finished.double()
        r.finished_diff = PairedDifference(reference, float(more.mean()), interval95(more))
    return EvaluationReport(results, episodes, seed, max_steps, reference)


def checked_states(problem, x) -> torch.Tensor:
    """`x` as `state_dtype[N, *state_shape]` on the problem's device, N >= 1: integer states of
    another integer dtype are converted when every value fits; anything else is refused, naming
    what is wrong."""
    shape = tuple(problem.state_shape)
    if not isinstance(x, torch.Tensor) or x.dim() != 1 + len(shape) or tuple(x.shape[1:]) != shape:
        got = tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__
        raise ValueError(f"initial_states must have the shape [N, *{shape}], got {got}")
    if len(x) == 0:
        raise ValueError("initial_states is empty: give at least one state")
    x = x.to(devices.of(problem))
    if x.dtype == problem.state_dtype:
        return x
    integer = not (x.is_floating_point() or x.is_complex() or x.dtype == torch.bool)
    target_integer = not (problem.state_dtype.is_floating_point or problem.state_dtype == torch.bool)
    converted = x.to(problem.state_dtype)
    if integer and target_integer and torch.equal(converted.to(x.dtype), x):
        return converted
    raise ValueError(
        f"initial_states must hold {problem.state_dtype} states (the problem's state_dtype), got {x.dtype}"
    )


def episodes_chunk(shared: dict, chunk) -> dict:
    """A backend task: the episodes `start..stop-1` of one controller (`episode_block`), of the
    batch whose first episode is `first`."""
    name, start, stop = chunk
    first = shared["first"]
    return episode_block(
        shared["problem"],
        shared["controllers"][name],
        shared["initial_states"][start - first : stop - first],
        torch.arange(start, stop, device=shared["initial_states"].device),
        shared["max_steps"],
        shared["seed"],
        name,
    )


def run_episodes(problem, controller, initial_states: torch.Tensor, max_steps: int, seed: int) -> ControllerResult:
    """All episodes of one controller, in one batch, on the evaluation's disturbance streams."""
    states = checked_states(problem, initial_states)
    block = episode_block(
        problem, as_controller(controller), states, torch.arange(len(states), device=states.device), max_steps, seed
    )
    return combine([block])


def episode_block(
    problem,
    controller,
    initial_states: torch.Tensor,
    episodes: torch.Tensor,
    max_steps: int,
    seed: int,
    name: str = "the controller",
) -> dict:
    """Episodes `episodes[n]` (their indices in the evaluation) from `initial_states[n]`, in one
    batch: their costs, which terminated, and the controller's work, decisions and seconds. A
    control outside U^l(x), a `step` result of the wrong shape or dtype and a non-finite cost are
    errors naming the controller `name` or `step`. The block that holds the evaluation's episode 0
    keeps its states (`first_episode`: what the trainer's GIF draws)."""
    work = getattr(controller, "work", None)  # a rollout controller's tally of what it simulated
    work_before = (0, 0) if work is None else (work.q_factors, work.agent_steps)
    costs = torch.zeros(len(initial_states), dtype=torch.float64, device=initial_states.device)
    clocked = Clocked(controller)

    first = [initial_states[0]] if len(episodes) and int(episodes[0]) == 0 else None  # the evaluation's episode 0

    def stage(t, index, x, u, after, g):
        if not bool(torch.isfinite(g).all()):
            state = x[~torch.isfinite(g)][0].tolist()
            raise ValueError(f"step returned the cost {g[~torch.isfinite(g)][0].item()} at the state {state}")
        costs.index_add_(0, index, g.to(torch.float64) * problem.discount**t)
        if first is not None and int(index[0]) == 0:  # `index` rises: episode 0 runs when it comes first
            first.append(after[0])

    generator = torch.Generator().manual_seed(seed)
    disturbance = episode_disturbances(problem, seed, episodes)
    final = play(problem, clocked, initial_states, disturbance, max_steps, generator, stage, f"controller {name!r}")
    return {
        "costs": costs.cpu(),
        "terminated": problem.is_terminal(final).cpu(),
        "q_factors": 0 if work is None else work.q_factors - work_before[0],
        "agent_steps": 0 if work is None else work.agent_steps - work_before[1],
        "decisions": clocked.decisions,
        "seconds": clocked.seconds,
        "first_episode": None if first is None else torch.stack(first).cpu(),
    }


def episode_disturbances(problem, seed: int, episodes: torch.Tensor):
    """`disturbance(t, index, x)` for `episodes.play`: the disturbances of the episodes
    `episodes[index]` (their numbers in the evaluation) at stage t, from the streams of (seed,
    episode), the same however the episodes are batched."""
    keys = streams.combine(streams.mix(torch.tensor(seed & 0xFFFFFFFF, device=episodes.device)), episodes)

    def disturbance(t: int, index: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        return problem.disturbance_from_uniform(streams.uniforms(keys[index], t, problem.disturbance_shape))

    return disturbance


class Clocked:
    """`controller` with the wall seconds of its calls and the decisions it made (states it was
    called on) counted."""

    def __init__(self, controller):
        self.controller, self.seconds, self.decisions = controller, 0.0, 0

    def __call__(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        start = time.perf_counter()
        u = self.controller(x, generator)
        self.seconds += time.perf_counter() - start
        self.decisions += len(x)
        return u


def combine(blocks: list[dict]) -> ControllerResult:
    """One controller's result from its `episode_block`s, in episode order."""
    per = max(sum(b["decisions"] for b in blocks), 1)
    return ControllerResult(
        costs=torch.cat([b["costs"] for b in blocks]),
        finished=torch.cat([b["terminated"] for b in blocks]),
        q_factors_per_decision=sum(b["q_factors"] for b in blocks) / per,
        agent_steps_per_decision=sum(b["agent_steps"] for b in blocks) / per,
        ms_per_decision=1000.0 * sum(b["seconds"] for b in blocks) / per,
        first_episode=next((b["first_episode"] for b in blocks if b["first_episode"] is not None), None),
    )
