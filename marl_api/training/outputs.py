"""What a run writes besides checkpoints: TensorBoard events, `metrics.jsonl`, the learning curve,
and tqdm progress bars.

A metrics entry (one an iteration) holds `iteration`, `states` (sampled), `held_out` (of them kept
out of the fits), `train` (`value_loss`; `value_held_out`: `mse` and `explained_variance` of J~_k on
the held-out states against their Monte Carlo targets; `improvement`: the one-agent minimisations of
the improvement step and the fractions of them that departed from mu^k's control (`departures`) and
did so by more than twice the standard error of the paired Q-factor difference (`significant`);
`policy_loss`; `policy_accuracy` and `policy_held_out_accuracy`, per agent, the fraction of training
and of held-out states where mu^{k+1} picks the rollout control; `held_out_departures`, how mu^{k+1}
predicts the held-out rollout controls where they are not mu^k's, `marl_api.training.distil.departures`), `work` (`q_factors`, `agent_steps`
of the iteration's training phases), `eval` (per controller the evaluation's JSON, see `assess`),
`policies` (`episodes`, and per policy alone, `controllers`, the same JSON on the
`trainer.policy_episodes` episodes: `policy`'s `paired_diff` is the step mu^{k+1} - mu^k; `kept`:
`policy` when mu^{k+1} is the next base (the step's mean is at most 0 and it finishes as many
episodes, or `trainer.keep_better` is false), else `base`, mu^k stays; absent in runs of older versions) and `time` (seconds a phase, the two evaluations `eval` and `policies`).
`time` and `*.ms_per_decision` are the only fields that differ between two runs with the same
config.
"""

from __future__ import annotations

import errno
import json
import math
import sys
import threading
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402
from torch.utils.tensorboard import SummaryWriter  # noqa: E402
from tqdm import tqdm  # noqa: E402

from marl_api.training.checkpoint import WriteError, write_atomic, write_error  # noqa: E402


def without_timing(entry: dict) -> dict:
    """A metrics entry without the fields that differ between two runs of one config (`time`,
    `eval.*.ms_per_decision`, `policies.controllers.*.ms_per_decision`)."""

    def untimed(results: dict) -> dict:
        return {name: {k: v for k, v in r.items() if k != "ms_per_decision"} for name, r in results.items()}

    entry = {k: v for k, v in entry.items() if k != "time"}
    entry["eval"] = untimed(entry["eval"])
    if "policies" in entry:
        entry["policies"] = dict(entry["policies"], controllers=untimed(entry["policies"]["controllers"]))
    return entry


def progress_bars(enabled: bool):
    """`bar(iterable, desc)`: a tqdm bar, silent when `enabled` is false or stderr is no terminal."""
    quiet = not enabled or not sys.stderr.isatty()

    def bar(iterable, desc: str):
        return tqdm(iterable, desc=desc, disable=quiet, leave=False)

    return bar


class Events:
    """The run's TensorBoard events in `<run>/tensorboard`, a context manager that closes them. A write that the file system refuses
    (the folder deleted, the disk full) is one `WriteError` naming the folder, like every other file
    of the run; the event writer's background thread, which meets the fault first, prints no
    traceback of its own (its error reaches the run at the next flush)."""

    def __init__(self, folder: Path, purge_step: int | None):
        self.folder = Path(folder)
        self.writer = self._guard(lambda: SummaryWriter(str(self.folder), purge_step=purge_step))
        self.previous_hook = threading.excepthook
        threading.excepthook = self._quiet_writer_thread

    def _quiet_writer_thread(self, args) -> None:
        if not type(args.thread).__module__.startswith("tensorboard."):
            self.previous_hook(args)

    def _guard(self, action):
        try:
            if hasattr(self, "writer") and not self.folder.is_dir():
                raise FileNotFoundError(errno.ENOENT, "the folder was removed", str(self.folder))
            return action()
        except (OSError, RuntimeError) as error:
            raise write_error(self.folder, error) from error

    def config(self, cfg) -> None:
        """The composed config as text, at step 0."""
        self._guard(lambda: self.writer.add_text("config", "```\n" + OmegaConf.to_yaml(cfg) + "\n```", 0))

    def iteration(self, entry: dict) -> None:
        """One iteration's scalars (`log_iteration`), flushed."""
        self._guard(lambda: log_iteration(self.writer, entry))

    def __enter__(self) -> "Events":
        return self

    def __exit__(self, error_type, error, traceback) -> None:
        """Close the writer; a fault in closing is the `WriteError` of the block only when the block
        raised nothing (the first fault is the one to report)."""
        try:
            self._guard(self.writer.close)
        except WriteError:
            if error_type is None:
                raise
        finally:
            threading.excepthook = self.previous_hook


def log_iteration(writer, entry: dict) -> None:
    """TensorBoard scalars of one iteration, at step `iteration`."""
    k = entry["iteration"]
    for name, result in entry["eval"].items():
        writer.add_scalar(f"eval/{name}/mean_cost", result["mean_cost"], k)
    if "policies" in entry:
        policies = entry["policies"]["controllers"]
        for name, result in policies.items():
            writer.add_scalar(f"policies/{name}/mean_cost", result["mean_cost"], k)
        writer.add_scalar("policies/step", policies["policy"]["paired_diff"]["mean"], k)
    train = entry["train"]
    writer.add_scalar("train/value_loss", train["value_loss"], k)
    for key, value in train["value_held_out"].items():
        writer.add_scalar(f"train/value_held_out/{key}", value, k)
    for key in ("departures", "significant"):
        writer.add_scalar(f"train/improvement/{key}", train["improvement"][key], k)
    writer.add_scalar("train/policy_loss", train["policy_loss"], k)
    if "cost_unit" in train:  # an iteration run before the cost unit has none
        writer.add_scalar("train/cost_unit", train["cost_unit"], k)
    if train.get("labels"):
        used = train["labels"]["tried"][train["labels"]["used"]]
        writer.add_scalar("train/labels/vs_base", used["vs_base"]["mean"], k)
        writer.add_scalar("train/labels/fallback", train["labels"]["used"], k)
    if train.get("label_rule"):
        rule = train["label_rule"]
        writer.add_scalar("train/label_rule/significance", rule["tried"][rule["chosen"]]["significance"], k)
    if train.get("deferral"):
        writer.add_scalar("train/defer_below", train["deferral"]["chosen"], k)
    for agent, value in enumerate(train["policy_accuracy"]):
        writer.add_scalar(f"train/policy_accuracy/agent_{agent}", value, k)
    for agent, value in enumerate(train["policy_held_out_accuracy"]):
        writer.add_scalar(f"train/policy_held_out_accuracy/agent_{agent}", value, k)
    for phase, seconds in entry["time"].items():
        writer.add_scalar(f"time/{phase}_s", seconds, k)
    for key, value in entry["work"].items():
        writer.add_scalar(f"work/{key}", value, k)
    writer.flush()


def strict_json(node):
    """`node` with every NaN or infinite float as None, so that it is strict JSON (RFC 8259 has no
    NaN): a statistic that is undefined, such as the explained variance of constant targets."""
    if isinstance(node, dict):
        return {key: strict_json(value) for key, value in node.items()}
    if isinstance(node, (list, tuple)):
        return [strict_json(value) for value in node]
    if isinstance(node, float) and not math.isfinite(node):
        return None
    return node


def write_metrics(run_dir: Path, metrics: list[dict]) -> None:
    """`metrics.jsonl`, one line an iteration, rewritten whole (so a resumed run never repeats one),
    in strict JSON (`strict_json`)."""
    lines = "".join(json.dumps(strict_json(entry), allow_nan=False) + "\n" for entry in metrics)
    write_atomic(run_dir / "metrics.jsonl", lambda tmp: tmp.write_text(lines))


def plot_learning_curve(metrics: list[dict], path: Path) -> None:
    """Mean cost of each controller per iteration, with its 95% interval; where the metrics have
    `policies`, also mu^{k+1} on the policy episodes (dashed, its interval too narrow to draw)."""
    figure, axes = plt.subplots(figsize=(8, 4.5))
    names = list(dict.fromkeys(name for entry in metrics for name in entry["eval"]))
    for name in names:
        rows = [(e["iteration"], e["eval"][name]) for e in metrics if name in e["eval"]]
        its = [k for k, _ in rows]
        means = [r["mean_cost"] for _, r in rows]
        errors = [[r["mean_cost"] - r["ci95"][0] for _, r in rows], [r["ci95"][1] - r["mean_cost"] for _, r in rows]]
        axes.errorbar(its, means, yerr=errors, marker="o", capsize=3, label=name)
    alone = [(e["iteration"], e["policies"]) for e in metrics if "policies" in e]
    if alone:  # mu^{k+1} on the policy episodes: intervals a few hundredths wide
        episodes = alone[-1][1]["episodes"]
        means = [p["controllers"]["policy"]["mean_cost"] for _, p in alone]
        axes.plot([k for k, _ in alone], means, "k--", marker="x", label=f"policy, {episodes} episodes")
    axes.set_xlabel("iteration k")
    axes.set_ylabel("mean cost (95% interval)")
    axes.set_xticks(sorted({e["iteration"] for e in metrics}))
    axes.set_title("approximate multiagent policy iteration")
    axes.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    figure.tight_layout()
    write_atomic(path, lambda tmp: figure.savefig(tmp, format="png", dpi=110))
    plt.close(figure)


def departures_line(d: dict) -> str:
    """The held-out departures from mu^k (`marl_api.training.distil.departures`), in words."""

    def share(value) -> str:
        return "n/a" if value is None else f"{value:.1%}"

    return (
        f"held-out departures from mu^k: the rollout departs in {d['labels']:.1%} of decisions, mu^(k+1) in "
        f"{d['policy']:.1%}; of mu^(k+1)'s departures {share(d['right'])} are the rollout's control, of the "
        f"rollout's {share(d['found'])} are mu^(k+1)'s"
    )


def labels_line(labels: dict) -> str:
    """What the improvement step's rollout cost against mu^k before it labelled any state."""
    tries = []
    for t in labels["tried"]:
        d = t["vs_base"]
        how = f"truncation {t['truncation']}" + (" + J~" if t["terminal_cost"] else "")
        tries.append(f"{how}: {t['mean_cost']:.3f}, {d['mean']:+.3f} [{d['ci95'][0]:+.3f}, {d['ci95'][1]:+.3f}]")
    used = labels["tried"][labels["used"]]
    return (
        f"labels: the improvement step's rollout against mu^k ({labels['tried'][0]['base_cost']:.3f}) on "
        f"{labels['episodes']} episodes: " + "; ".join(tries) + f"; labels from truncation {used['truncation']}"
    )


def tries_text(tried: list, name, against: str) -> str:
    """Each try's `name(t)` and mean cost, the later ones with their paired difference `t[against]`
    to the first's, joined by semicolons."""
    parts = []
    for i, t in enumerate(tried):
        d = t[against]
        paired = "" if i == 0 else f", {d['mean']:+.3f} [{d['ci95'][0]:+.3f}, {d['ci95'][1]:+.3f}]"
        parts.append(f"{name(t)}: {t['mean_cost']:.3f}{paired}")
    return "; ".join(parts)


def rule_line(rule: dict) -> str:
    """The networks distilled under each significance rule of the labels, alone, against the first's."""
    tries = tries_text(rule["tried"], lambda t: f"significance {t['significance']:g}", "vs_first")
    chosen = rule["tried"][rule["chosen"]]["significance"]
    return f"label rule: the networks alone on {rule['episodes']} episodes: {tries}; kept {chosen:g}"


def deferral_line(deferral: dict) -> str:
    """mu^{k+1} alone, never deferring to the heuristic and deferring below each threshold."""
    tries = tries_text(
        deferral["tried"], lambda t: f"below {t['confidence']:g} (finished {t['terminated']:.4f})", "vs_none"
    )
    return (
        f"deferral to the heuristic, mu^(k+1) alone on {deferral['episodes']} episodes: {tries}; "
        f"kept {deferral['chosen']:g}"
    )


def iteration_table(entry: dict) -> str:
    """One iteration's evaluation as a text table (mean, interval, paired difference to `base`)."""
    head = f"{'controller':<17}{'mean cost':>10}{'95% interval':>19}{'vs base (paired)':>27}{'terminated':>11}"
    rows = [f"iteration {entry['iteration']}", head]
    for name, r in entry["eval"].items():
        d = r["paired_diff"]
        diff = "" if name == "base" else f"{d['mean']:+.3f} [{d['ci95'][0]:+.3f}, {d['ci95'][1]:+.3f}]"
        lo, hi = r["ci95"]
        rows.append(f"{name:<17}{r['mean_cost']:>10.3f}{f'[{lo:.3f}, {hi:.3f}]':>19}{diff:>27}{r['terminated']:>11.3f}")
    rollouts = ("autonomous_base", "base_multiagent") if "autonomous" in entry["eval"] else ()
    if not rollouts:
        rows.append("rollout controllers: not evaluated at this iteration (trainer.rollout_every)")
    for reference in rollouts:
        d = entry["eval"]["autonomous"][f"paired_diff_vs_{reference}"]
        cost = entry["eval"][reference]["mean_cost"]
        share = f" ({d['mean'] / cost:+.1%})" if cost != 0 else ""  # a reference of cost 0 (an optimum) has no share
        rows.append(f"autonomous - {reference}: {d['mean']:+.3f} [{d['ci95'][0]:+.3f}, {d['ci95'][1]:+.3f}]{share}")
    if "policies" in entry:
        p = entry["policies"]["controllers"]
        d = p["policy"]["paired_diff"]
        kept = {"policy": "", "base": "; mu^(k+1) costs more or finishes fewer: mu^k stays the base"}[
            entry["policies"].get("kept", "policy")
        ]
        rows.append(
            f"the policies alone on {entry['policies']['episodes']} paired episodes: "
            f"mu^k {p['base']['mean_cost']:.3f}, mu^(k+1) {p['policy']['mean_cost']:.3f}, "
            f"step {d['mean']:+.3f} [{d['ci95'][0]:+.3f}, {d['ci95'][1]:+.3f}]{kept}"
        )
    t = entry["train"]
    if t.get("labels"):
        rows.append(labels_line(t["labels"]))
    if t.get("label_rule"):
        rows.append(rule_line(t["label_rule"]))
    if t.get("deferral"):
        rows.append(deferral_line(t["deferral"]))
    held = ", ".join(f"{a:.3f}" for a in t["policy_held_out_accuracy"])
    rows.append(
        f"value J~: held-out mse {t['value_held_out']['mse']:.3f}, explained variance "
        f"{t['value_held_out']['explained_variance']:.3f}; improvement: {t['improvement']['departures']:.1%} "
        f"of agent decisions depart from the base, {t['improvement']['significant']:.1%} significantly; "
        f"distilled policy held-out accuracy per agent: {held}"
    )
    if t.get("held_out_departures"):
        rows.append(departures_line(t["held_out_departures"]))
    rows.append("seconds: " + ", ".join(f"{phase} {s:.1f}" for phase, s in entry["time"].items()))
    return "\n".join(rows)
