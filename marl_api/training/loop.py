"""The approximate multiagent policy iteration loop (Fig. 7, Section IV-D).

Iteration k, with base policy mu^k (mu^0 the problem's heuristic):

1. sample states from trajectories of mu^k (`sample`); a fraction `trainer.holdout` of them,
   spread evenly, is held out of the fits of phases 2 and 4 to measure them;
2. Monte Carlo costs-to-go of mu^k there, fit J~_k (`value`; at iteration 0 J~'s output is
   calibrated to the targets' mean and spread, `ValueNetwork.calibrate`);
   (`run_iteration` reads these phases in turn: `sampled`, `fitted_value`, `checked_labels`,
   `improved`, `distilled`, `chosen_rule`, then the second pass of `trainer.revisit`, the
   deferral to the heuristic and the evaluations)
3. multiagent rollout controls of mu^k there, truncation T, terminal cost J~_k, with
   `trainer.improve_samples[k]` samples a Q-factor (`improve`), once those settings are seen to
   improve on mu^k on the first `trainer.label_episodes` evaluation episodes (else the base policy
   is simulated to the end: `improve.checked_labels`), under the step's significance rule and each
   of `trainer.alternative_significance` from the same trajectories;
4. distil them into the policy network, warm-started from mu^k: mu^{k+1} (`distil`), with the
   Q-factors in the problem's unit of cost (`sample.cost_unit`); the same for the labels under
   each alternative rule, an alternative's network going on only when it plays clearly better
   alone on fresh episodes (`chosen_rule`); after a second pass on the states mu^{k+1} reaches
   (`trainer.revisit`), the threshold below which mu^{k+1} defers to the heuristic
   (`marl_api.training.deferral`);
5. paired evaluation on the fixed evaluation episodes (`assess`; the multiagent rollout of mu^k
   read from the label check where it played the same controller on them, `replayed`), and of
   the policies alone, mu^k and mu^{k+1}, on a second, larger fixed set of
   `trainer.policy_episodes` episodes (`compare_policies`); log, checkpoint.

Each phase draws from the generator of (seed, k, phase), so an iteration recomputed from the
checkpoint it started from is the same, bit for bit, as the first time. Phases 2, 3 and 5 run on
the configured backend (`backend=local` or `backend=ray`, `marl_api.backends`) with the same
result on either (the reformulated improvement too: its prefix exploration draws from a stream
keyed by the state's index in the phase); a backend that fails mid-iteration stops the run before
its checkpoint, so the last good checkpoint stays.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import torch
from omegaconf import OmegaConf

from marl_api.backends import BackendError, make_backend
from marl_api.evaluation import clearly_better, evaluate
from marl_api.policies.networks import NetworkPolicy, TerminalCost, policy_features
from marl_api.rollout.qfactors import Work
from marl_api.rollout.settings import present
from marl_api.training import animation, checkpoint, outputs
from marl_api.training.assess import alone, assess, compare_policies, evaluation_states, iteration_controllers
from marl_api.training.deferral import chosen_deferral
from marl_api.training.distil import Targets, accuracy, departures, distil
from marl_api.training.load import kept_the_heuristic
from marl_api.training.improve import Step, checked_labels, multiagent_controls, reformulated_controls
from marl_api.training.sample import cost_unit, sample_states
from marl_api.training.seeding import phase_generator
from marl_api.training.state import TrainerState, to_checkpoint
from marl_api.training.value import cost_to_go, fit_value, held_out_error


class TrainingDiverged(RuntimeError):
    """A loss became NaN or infinite; the run stops and its last good checkpoint stays."""


log = logging.getLogger(__name__)


def kept_checkpoint(run_dir: Path) -> str:
    """Where the run can resume from: its newest readable checkpoint."""
    if not Path(run_dir).is_dir():
        return f"the run folder {run_dir} is gone, with its checkpoints"
    try:
        good = checkpoint.newest_good(run_dir, say=lambda text: None)
    except checkpoint.RefusedCheckpoint as error:
        return str(error)
    return f"the last good checkpoint is {good[0]}" if good else "no checkpoint was written yet"


def check_finite(name: str, loss: float, iteration: int, run_dir: Path) -> None:
    if not math.isfinite(loss):
        raise TrainingDiverged(f"{name} became {loss} at iteration {iteration}; stopping ({kept_checkpoint(run_dir)})")


@dataclass
class Iteration:
    """What the phases of iteration k share: the run, mu^k (`base`), the work simulated, and the
    clock that times each phase (`lap`)."""

    k: int
    problem: object
    cfg: object
    state: TrainerState
    run_dir: Path
    bar: object
    backend: object
    base: object = None
    work: Work = field(default_factory=Work)
    seconds: dict = field(default_factory=dict)
    clock: float = field(default_factory=time.perf_counter)

    def generator(self, phase: str) -> torch.Generator:
        return phase_generator(self.cfg.trainer.seed, self.k, phase)

    def lap(self, phase: str) -> None:
        """End `phase`: its seconds, logged."""
        now = time.perf_counter()
        self.seconds[phase], self.clock = now - self.clock, now
        log.info("iteration %d: %s phase done in %.1f s", self.k, phase, self.seconds[phase])


class Labels(NamedTuple):
    """The improvement step's labels at a set of states (`improved`)."""

    controls: torch.Tensor
    previous: torch.Tensor
    q_table: torch.Tensor


def run_iteration(
    k: int,
    problem,
    cfg,
    state: TrainerState,
    eval_states: torch.Tensor,
    policy_states: torch.Tensor,
    run_dir: Path,
    bar,
    backend=None,
):
    """One iteration of Fig. 7, the phases of the module docstring in turn; returns its metrics
    entry (`backend` None: in-process)."""
    it = Iteration(k, problem, cfg, state, run_dir, bar, backend)
    heuristic = problem.base_policy()
    if k == 0 or not kept_the_heuristic(state.base, state.metrics):
        state.base = None if k == 0 else copy.deepcopy(state.policy)
    it.base = heuristic if state.base is None else NetworkPolicy(problem, state.base)  # mu^k
    x, fit, held = sampled(it, it.base, cfg.trainer.states, it.generator("sample"))
    it.lap("sample")
    terminal_cost, value = fitted_value(it, x, fit, held)
    it.lap("value")
    step = Step(problem, it.base, improvement_settings(cfg, k), terminal_cost, cfg.trainer.chunk, backend, bar)
    labels_check, known = None, {}
    if cfg.trainer.label_episodes > 0:
        label_states = eval_states[: cfg.trainer.label_episodes]
        checked, labels_check, played = checked_labels(step, cfg.rollout.significance, label_states, cfg.eval)
        known = replayed(cfg, step, played, len(eval_states))
        step = checked
    it.lap("labels")
    improve_work = Work()
    labels, *rivals = improved(it, step, x, it.generator("improve"), improve_work, alternative_rules(cfg))
    it.lap("improve")
    unit = cost_unit(problem, it.base, x, it.generator("cost_unit"))
    state.policy.defer_below(0.0)  # mu^k's threshold is not mu^{k+1}'s: it is chosen again (`deferral`)
    start = copy.deepcopy((state.policy.state_dict(), state.policy_optimizer.state_dict()))  # mu^k's, warm start
    policy_loss = distilled(it, x, labels, unit, fit, "distil")
    it.lap("distil")
    step, labels, policy_loss, rule = chosen_rule(it, Distilled(step, labels, policy_loss), rivals, x, unit, fit, start)
    if rule is not None:
        it.lap("rule")
    if cfg.trainer.revisit > 0:  # the states mu^{k+1} reaches itself, labelled by rollout of mu^k
        generator = it.generator("revisit")  # the second pass's sampling, then its labels
        y, fit_y, held_y = sampled(it, NetworkPolicy(problem, state.policy), revisit_states(cfg), generator)
        [more] = improved(it, step, y, generator, Work())
        x, fit, held = torch.cat([x, y]), torch.cat([fit, fit_y]), torch.cat([held, held_y])
        labels = Labels(*(torch.cat(pair) for pair in zip(labels, more)))
        policy_loss = distilled(it, x, labels, unit, fit, "redistil")
        it.lap("revisit")
    deferral = None
    if cfg.trainer.defer_below and state.policy.heuristic_input:
        deferral = chosen_deferral(
            problem,
            state.policy,
            cfg.trainer.defer_below,
            cfg.trainer.policy_episodes,
            cfg.eval,
            it.generator("defer"),
            backend,
            bar,
        )
        it.lap("defer")
    features = policy_features(problem, x, **state.policy.inputs)
    mask = problem.control_mask(x)
    agent_accuracy = accuracy(state.policy, features[fit], mask[fit], labels.controls[fit], labels.previous[fit])
    held_accuracy = accuracy(state.policy, features[held], mask[held], labels.controls[held], labels.previous[held])
    held_departures = departures(
        state.policy, features[held], mask[held], labels.controls[held], labels.previous[held], it.base(x[held])
    )
    controllers = state_controllers(problem, cfg, state, heuristic)
    evaluated = controllers if evaluates_rollouts(cfg.trainer, k) else alone(controllers)
    report, evaluation = assess(problem, evaluated, eval_states, cfg.eval, backend, bar, known)
    it.lap("eval")
    policies = compare_policies(problem, controllers, policy_states, cfg.eval, backend, bar)
    policies["kept"] = keep_the_better(state, policies, k, problem.discount) if cfg.trainer.keep_better else "policy"
    kept = policies["kept"] == "policy"  # else the controllers after this iteration are not those evaluated
    state.episodes = {name: report[name].first_episode for name in report} if kept else {}
    it.lap("policies")
    train = {
        **value,
        "cost_unit": unit,
        "improvement": improvement_summary(improve_work),
        "labels": labels_check,
        "label_rule": rule,
        "deferral": deferral,
        "policy_loss": policy_loss,
        "policy_accuracy": agent_accuracy,
        "policy_held_out_accuracy": held_accuracy,
        "held_out_departures": held_departures,
    }
    return {
        "iteration": k,
        "states": len(x),
        "held_out": int(held.sum()),
        "train": train,
        "work": {"q_factors": it.work.q_factors, "agent_steps": it.work.agent_steps},
        "eval": evaluation,
        "policies": policies,
        "time": it.seconds,
    }


class Distilled(NamedTuple):
    """An improvement step, its labels and the last epoch's loss of the network distilled from them."""

    step: Step
    labels: Labels
    loss: float


def alternative_rules(cfg) -> list[float]:
    """The significance rules whose labels `chosen_rule` distils beside the step's own
    (`trainer.alternative_significance`; none without `trainer.label_episodes` to compare on)."""
    return list(cfg.trainer.alternative_significance) if cfg.trainer.label_episodes > 0 else []


def chosen_rule(
    it: Iteration, first: Distilled, rivals: list[Labels], x: torch.Tensor, unit: float, fit: torch.Tensor, start: tuple
):
    """Phase 4, the labels' rule: `(step, labels, loss, report)` of the labels whose network does
    best alone (`report` None when only one rule is tried).

    The labels of a one-agent minimisation under the plain argmin follow Monte Carlo noise where
    the Q-factors' spread is large against their margins, and a network distilled from noise
    departs from the base where nothing is gained; under the significance rule it keeps the base
    wherever the gain is not clear, which loses the small true gains that averaging over many
    states recovers. Which is better depends on the problem and on mu^k, so the improvement step
    labelled the same states under each rule of `alternative_rules` too (`rivals`, from the same
    samples: `improved`), each rival's network is distilled from the same warm start `start`
    (mu^k's weights and optimizer), and the networks alone play `trainer.label_episodes` fresh paired
    episodes; in turn each alternative replaces the network chosen so far only when it plays
    clearly better (`clearly_better`: without discount, finishing clearly more episodes, else a
    paired cost difference whose 95% interval lies below 0), as the deferral is chosen."""
    cfg, state, problem = it.cfg, it.state, it.problem
    if not rivals:
        return (*first, None)
    networks = [copy.deepcopy((state.policy.state_dict(), state.policy_optimizer.state_dict()))]
    tried = [first]
    for z, labels in zip(alternative_rules(cfg), rivals):
        state.policy.load_state_dict(start[0])
        state.policy_optimizer.load_state_dict(start[1])
        rival = dataclasses.replace(first.step, rollout=OmegaConf.merge(first.step.rollout, {"significance": z}))
        tried.append(Distilled(rival, labels, distilled(it, x, labels, unit, fit, "distil")))
        networks.append(copy.deepcopy((state.policy.state_dict(), state.policy_optimizer.state_dict())))
    generator = it.generator("rule")
    states = problem.sample_initial(cfg.trainer.label_episodes, generator)
    seed = int(torch.randint(1 << 31, (1,), generator=generator, device="cpu"))
    controllers = {}
    for i, weights in enumerate(networks):
        network = copy.deepcopy(state.policy)
        network.load_state_dict(weights[0])
        controllers[f"rule_{i}"] = NetworkPolicy(problem, network)
    results = list(
        evaluate(problem, controllers, states, cfg.eval.max_steps, seed, backend=it.backend, progress=it.bar).values()
    )
    chosen = 0
    for i, result in enumerate(results[1:], 1):
        if clearly_better(result, results[chosen], problem.discount):
            chosen = i
    report = {"episodes": len(states), "tried": [], "chosen": chosen}
    for result, option in zip(results, tried):
        diff = result.to_json().get("paired_diff", {"mean": 0.0, "ci95": [0.0, 0.0]})  # none for the first
        report["tried"].append(
            {
                "significance": option.step.rollout.significance,
                "mean_cost": result.mean,
                "vs_first": {"mean": diff["mean"], "ci95": diff["ci95"]},
                "terminated": result.terminated,
            }
        )
    state.policy.load_state_dict(networks[chosen][0])
    state.policy_optimizer.load_state_dict(networks[chosen][1])
    return (*tried[chosen], report)


GIF = ("base", "base_multiagent", "policy", "autonomous")  # the controllers the episode GIF shows


def evaluates_rollouts(trainer, k: int) -> bool:
    """Whether iteration k evaluates the rollout controllers: every `trainer.rollout_every`-th
    iteration and the last."""
    return (k + 1) % trainer.rollout_every == 0 or k == trainer.iterations - 1


def replayed(cfg, step: Step, played, episodes: int) -> dict:
    """The label check's results that the evaluation would play again, `{"base_multiagent":
    result}` or `{}`: the check's first try is the multiagent rollout of mu^k with J~_k under the
    evaluation's significance rule (`checked_labels`), which is the evaluation's `base_multiagent`
    when the improvement step's settings are the evaluation's (`rollout`, but for the step's
    significance) and the check played all `episodes` evaluation episodes."""
    same = present(OmegaConf.merge(step.rollout, {"significance": cfg.rollout.significance})) == present(cfg.rollout)
    if not same or played.episodes != episodes:
        return {}
    return {"base_multiagent": played["labels"]}


def revisit_states(cfg) -> int:
    """How many states the second pass samples from mu^{k+1}'s trajectories (`trainer.revisit`)."""
    return max(1, round(cfg.trainer.revisit * cfg.trainer.states))


def sampled(it: Iteration, policy, states: int, generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """`(x, fit, held)`: states of `policy`'s trajectories with epsilon exploration (phase 1), and
    which of them the fits use and which are held out."""
    t = it.cfg.trainer
    x = sample_states(it.problem, policy, states, t.trajectories, t.horizon, t.exploration, generator, it.bar)
    return (x, *held_out(len(x), t.holdout, x.device))


def fitted_value(it: Iteration, x: torch.Tensor, fit: torch.Tensor, held: torch.Tensor) -> tuple:
    """Phase 2: `(J~_k as terminal cost or None, metrics)`, J~_k fitted to Monte Carlo costs-to-go of
    mu^k at `x[fit]` (its output calibrated to them at iteration 0)."""
    cfg, state, generator = it.cfg, it.state, it.generator("value")
    targets = cost_to_go(
        it.problem,
        it.base,
        x,
        cfg.value,
        generator,
        cfg.rollout.max_batch,
        it.work,
        it.backend,
        cfg.trainer.chunk,
        it.bar,
    )
    features = it.problem.features(x)
    if it.k == 0:
        state.value.calibrate(targets[fit])
    loss = fit_value(state.value, state.value_optimizer, features[fit], targets[fit], cfg.value, generator, it.bar)
    check_finite("the value loss", loss, it.k, it.run_dir)
    metrics = {"value_loss": loss, "value_held_out": held_out_error(state.value, features[held], targets[held])}
    return (TerminalCost(it.problem, state.value) if cfg.trainer.terminal_cost else None), metrics


def improved(it: Iteration, step: Step, x: torch.Tensor, generator, work: Work, rivals=()) -> list[Labels]:
    """Phase 3: the labels at the states `x`, one `Labels` a significance rule (the step's, then
    each of `rivals`, sharing their trajectories where they choose alike: `multiagent_controls`):
    the improvement step's multiagent rollout controls of mu^k (eq. 8), the prefixes each agent's
    control was chosen after (the controls themselves, but on the reformulated problem, Section
    IV-E) and the Q-factors; the step's own rule's work added to `work`, every rule's to the
    iteration's, with a warning when trajectories were cut."""
    works = [work, *(Work() for _ in rivals)]
    if it.cfg.policy.reformulated:
        prefix_exploration = it.cfg.policy.prefix_exploration
        labels = [
            Labels(*triple) for triple in reformulated_controls(step, x, prefix_exploration, generator, works, rivals)
        ]
    else:
        labels = [Labels(u, u, table) for u, table in multiagent_controls(step, x, generator, works, rivals)]
    total = Work()
    for rule_work in works:
        total.add(rule_work)
    it.work.add(total)
    warn_unfinished(total, it.k)
    return labels


def distilled(it: Iteration, x: torch.Tensor, labels: Labels, unit: float, fit: torch.Tensor, phase: str) -> float:
    """Phase 4: distil the labels at the states `x[fit]` into `state.policy` (the Q-factors in the
    problem's unit of cost, `unit`); the last epoch's loss, checked finite."""
    cfg, problem, state = it.cfg, it.problem, it.state
    features = policy_features(problem, x, **state.policy.inputs)
    targets = Targets(
        features[fit],
        problem.control_mask(x)[fit],
        labels.controls[fit],
        labels.previous[fit],
        (labels.q_table / unit)[fit],
    )
    loss = distil(state.policy, state.policy_optimizer, targets, cfg.policy, it.generator(phase), it.bar)
    check_finite("the policy loss", loss, it.k, it.run_dir)
    return loss


def warn_unfinished(work: Work, k: int) -> None:
    if work.unfinished:
        log.warning(
            "iteration %d: %d trajectories of mu^k did not terminate within the rollouts' max_steps and were cut "
            "there (a base policy that loops from some states)",
            k,
            work.unfinished,
        )


def keep_the_better(state: TrainerState, policies: dict, k: int, discount: float) -> str:
    """Which policy goes on as the base of iteration k + 1 (`trainer.keep_better`): `"policy"`,
    mu^{k+1}, unless it costs more than mu^k on the policy episodes (the mean of the paired step
    is above 0; a step of exactly 0, such as policy iteration's moves between policies of equal
    cost on a deterministic problem, is taken) or finishes fewer of them, else `"base"`. Episodes
    stop at `eval.max_steps` and cost what they cost until then, so a policy that never terminates
    from some states can look cheap when the cap is short. Without discount (a stochastic shortest
    path problem, `discount` 1) an episode that never ends costs without bound, so mu^{k+1} is
    refused when it finishes clearly fewer episodes (the 95% interval of the paired difference in
    episodes finished below 0), whatever its capped cost; with a discount, or when the shortfall
    is within the noise, one that finishes fewer is taken only when it is clearly cheaper (its
    step's 95% interval below 0), and the next iteration samples the states it loops in. When
    mu^k stays and is a network, `state.policy` takes its weights back, so that the checkpoint's
    policy is never worse than its base (while mu^k is the heuristic, the next iteration's base
    stays the heuristic: `kept_the_heuristic`)."""
    base, policy = policies["controllers"]["base"], policies["controllers"]["policy"]
    step = policy["paired_diff"]
    fewer = policy["finished_diff"]["ci95"]  # null with one episode
    improper = discount == 1 and fewer is not None and fewer[1] < 0
    if not improper and step["mean"] <= 0 and (policy["terminated"] >= base["terminated"] or step["ci95"][1] < 0):
        return "policy"
    log.warning(
        "iteration %d: mu^(k+1) costs more than mu^k or finishes fewer of the %d policy episodes (step %+.3f "
        "[%+.3f, %+.3f], finished %.4f against %.4f%s); mu^k stays the base policy",
        k,
        policies["episodes"],
        step["mean"],
        *step["ci95"],
        policy["terminated"],
        base["terminated"],
        ", clearly fewer, and an episode that never ends costs without bound" if improper else "",
    )
    if state.base is not None:
        state.policy.load_state_dict(state.base.state_dict())
    return "base"


def improvement_settings(cfg, k: int):
    """The rollout settings of iteration k's improvement step: `rollout`'s, with the samples
    `trainer.improve_samples[k]` and the significance `trainer.improve_significance[k]` (each
    list's last entry after its end)."""
    return OmegaConf.merge(
        cfg.rollout,
        {
            "samples": scheduled(cfg.trainer.improve_samples, k),
            "significance": scheduled(cfg.trainer.improve_significance, k),
        },
    )


def scheduled(schedule, k: int):
    """Entry k of a per-iteration schedule, its last entry for the iterations after it."""
    return schedule[min(k, len(schedule) - 1)]


def held_out(n: int, fraction: float, device=None) -> tuple[torch.Tensor, torch.Tensor]:
    """`(fit, held)`, `bool[n]` each (on `device`): `floor(n fraction)` states spread evenly over
    the sample are held out of the value fit and the distillation, to measure both on states they
    did not see."""
    i = torch.arange(n + 1, dtype=torch.float64, device=device)
    steps = torch.floor(i * fraction)
    held = steps[1:] > steps[:-1]
    return ~held, held


def improvement_summary(work: Work) -> dict:
    """What the improvement step's one-agent minimisations found (`Work.tally`), as fractions."""
    n = max(work.minimisations, 1)
    return {"minimisations": work.minimisations, "departures": work.departures / n, "significant": work.significant / n}


def state_controllers(problem, cfg, state: TrainerState, heuristic, policy=None) -> dict:
    """The controllers of the last completed iteration k, from the trainer's state alone (mu^k,
    mu^{k+1}, J~_k; `policy` in place of mu^{k+1}'s network when given): those it evaluated, and
    those the episode GIF replays."""
    base = heuristic if state.base is None else NetworkPolicy(problem, state.base)
    terminal_cost = TerminalCost(problem, state.value) if cfg.trainer.terminal_cost else None
    return iteration_controllers(
        problem,
        base,
        NetworkPolicy(problem, state.policy) if policy is None else policy,
        cfg.rollout,
        terminal_cost,
        heuristic if state.base is not None else None,
    )


def repair(run_dir: Path, state: TrainerState, cfg, events: outputs.Events) -> None:
    """Bring a resumed run's folder in line with its checkpoint, whatever moment the last process
    was killed at: the TensorBoard events from the checkpoint's iteration on (the writer purged
    them), `metrics.jsonl` and the learning curve are rewritten from its metrics, checkpoints
    beyond `keep_last` and temporary files of interrupted writes are removed (the GIF is written
    again at the end of `train`)."""
    if state.iteration <= 0:  # step 0 was purged with the rest
        events.config(cfg)
    if state.metrics:
        events.iteration(state.metrics[-1])
        outputs.write_metrics(run_dir, state.metrics)
        outputs.plot_learning_curve(state.metrics, run_dir / "learning_curve.png")
    checkpoint.prune(run_dir, cfg.trainer.keep_last, state.iteration, say=log.warning)
    for partial in [*run_dir.glob("*.tmp"), *run_dir.glob("*.tmp.*")]:
        partial.unlink()


def train(cfg, problem, run_dir: Path, state: TrainerState, say=print, stop: int | None = None) -> list[dict]:
    """Run iterations `state.iteration + 1 .. trainer.iterations - 1` in `run_dir` (`stop`: at most
    `stop - 1`, for a command that stops early, the run's config unchanged); the metrics."""
    run_dir = Path(run_dir)
    if cfg.trainer.threads > 0:
        torch.set_num_threads(cfg.trainer.threads)
    first = state.iteration + 1
    resumed = first > 0 or (run_dir / "tensorboard").is_dir()  # a run killed before its first checkpoint too
    last = cfg.trainer.iterations if stop is None else min(stop, cfg.trainer.iterations)
    bar = outputs.progress_bars(cfg.progress)
    eval_states = evaluation_states(problem, cfg.eval)
    policy_states = evaluation_states(problem, cfg.eval, cfg.trainer.policy_episodes)
    with outputs.Events(run_dir / "tensorboard", purge_step=max(state.iteration, 0) if resumed else None) as events:
        if resumed:
            repair(run_dir, state, cfg, events)
        else:
            events.config(cfg)
        if first >= last:
            say(f"all {last} iterations are done; raise trainer.iterations to go on")
        backend = make_backend(cfg.backend)
        try:
            for k in range(first, last):
                try:
                    entry = run_iteration(k, problem, cfg, state, eval_states, policy_states, run_dir, bar, backend)
                except BackendError as err:
                    raise BackendError(f"{err}; iteration {k} stopped ({kept_checkpoint(run_dir)})") from err
                state.iteration = k
                state.metrics.append(entry)
                checkpoint.save(run_dir, to_checkpoint(state, cfg), cfg.trainer.keep_last)
                events.iteration(entry)
                outputs.write_metrics(run_dir, state.metrics)
                outputs.plot_learning_curve(state.metrics, run_dir / "learning_curve.png")
                say(outputs.iteration_table(entry))
        finally:
            backend.close()
    if state.iteration >= 0 and cfg.trainer.gif and problem.scene(eval_states[0]) is None:
        say(f"no episode.gif: {type(problem).__name__} has no scene() to draw (trainer.gif=false says nothing)")
    elif state.iteration >= 0 and cfg.trainer.gif:
        animation.save_gif(problem, gif_episodes(problem, cfg, state, eval_states[0]), run_dir / "episode.gif")
    return state.metrics


def gif_episodes(problem, cfg, state: TrainerState, x0: torch.Tensor) -> dict:
    """Evaluation episode 0 of the final controllers (`GIF`), each as its states: as the last
    iteration's evaluation played it where this process ran that iteration and kept its
    controllers (`state.episodes`), else played again from `x0` with the evaluation's seed, which
    gives the same episode."""
    heuristic = problem.base_policy()  # the run's policy when its last iteration kept it
    controllers = state_controllers(
        problem, cfg, state, heuristic, heuristic if kept_the_heuristic(state.base, state.metrics) else None
    )
    return {
        name: state.episodes[name]
        if state.episodes.get(name) is not None
        else animation.episode(problem, controllers[name], x0, cfg.eval.seed, cfg.eval.max_steps)
        for name in GIF
    }
