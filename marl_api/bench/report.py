"""The benchmark report: a console table, `BENCHMARKS.md` and `BENCHMARKS.json` beside it.

The Markdown holds the machine, the exact command, the targets, and per suite its figures
(median over repeats, spread as min - max), its exactness checks, its peak resident memory and
the load average it ran under. A hand-written section that starts with `NOTES_HEADING` (what the
profiles showed and what each fix gained) is kept from the existing file when the report is
rewritten. Each file is replaced whole or not at all (`write_atomic`).
"""

from __future__ import annotations

import json
from pathlib import Path

from marl_api.training.checkpoint import write_atomic

NOTES_HEADING = "## Profile and fixes"


def value(v: float, unit: str) -> str:
    """A figure in its unit, with the precision it deserves."""
    if unit == "agent-steps/s":
        return f"{v / 1e6:.2f} M" if abs(v) >= 1e5 else f"{v / 1e3:.2f} k"
    if unit == "x":
        return f"{v:.2f}"
    return f"{v:.4g}"


def _work(work: dict) -> str:
    return ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in work.items())


def _load(suite) -> str:
    start, end = suite.load.get("start"), suite.load.get("end")
    return "unknown" if start is None else f"{start[0]:.2f} -> {end[0]:.2f}"


def table(results) -> str:
    """The console table: one row a figure."""
    rows = [f"{'suite':<9} {'figure':<62} {'median':>12} {'min':>12} {'max':>12} unit"]
    rows.append("-" * len(rows[0]))
    for suite in results:
        for f in suite.figures:
            low, high = f.spread
            rows.append(
                f"{suite.name:<9} {f.name[:62]:<62} {value(f.median, f.unit):>12} {value(low, f.unit):>12} "
                f"{value(high, f.unit):>12} {f.unit}"
            )
    for suite in results:
        if suite.skipped:
            rows.append(f"skipped {suite.name}: {suite.skipped}")
        for t in suite.targets:
            verdict = "met" if t.met else "NOT MET"
            rows.append(
                f"target  {t.description}: {value(t.measured, t.unit)} {t.unit} "
                f"({'<=' if t.at_most else '>='} {value(t.limit, t.unit)}) {verdict}"
            )
        for check, ok in suite.checks.items():
            if not ok:
                rows.append(f"CHECK FAILED  {suite.name}: {check}")
    return "\n".join(rows)


def markdown(results, machine: dict, command: str, date: str, quick: bool) -> str:
    lines = [
        "# Benchmarks",
        "",
        f"Written by `marl-bench` (`marl_api/cli/bench.py`, suites in `marl_api/bench/`) on {date}"
        f"{' in quick mode (small sizes: no target is checked)' if quick else ''}.",
        "",
        "Command:",
        "",
        "```bash",
        command,
        "```",
        "",
        "## Machine",
        "",
        "| device | CPU | cores | torch | torch threads | OMP_WAIT_POLICY | Python | platform |",
        "|---|---|---|---|---|---|---|---|",
        f"| {machine.get('device', 'cpu')} | {machine['cpu']} | {machine['cores']} | {machine['torch']} | "
        f"{machine['torch_threads']} | {machine['omp_wait_policy']} | {machine['python']} | {machine['platform']} |",
        "",
        "Each suite's load average (1 min, start -> end) is given with it: above the number of cores, "
        "other processes shared the machine and the times are pessimistic.",
        "",
    ]
    targets = [(s, t) for s in results for t in s.targets]
    if targets:
        lines += ["## Targets", "", "| target | measured | limit | met |", "|---|---|---|---|"]
        for _, t in targets:
            lines.append(
                f"| {t.description} | {value(t.measured, t.unit)} {t.unit} | "
                f"{'<=' if t.at_most else '>='} {value(t.limit, t.unit)} {t.unit} | "
                f"{'yes' if t.met else '**no**'} |"
            )
        lines.append("")
        if not all(t.met for _, t in targets):
            lines += [
                f"A target not met is explained under `{NOTES_HEADING}` below: the profile, and what would close it.",
                "",
            ]
    for suite in results:
        lines += [f"## {suite.name}", ""]
        lines += [f"- {note}" for note in suite.notes]
        lines += [
            f"- peak resident memory {suite.peak_rss_mib:.0f} MiB ({suite.peak_increase_mib:.0f} MiB above its "
            f"start; {suite.memory_method}); load average {_load(suite)}; {suite.seconds:.1f} s wall, "
            f"{suite.cpu_seconds:.1f} s CPU",
            "",
        ]
        if suite.skipped:
            continue
        lines += ["| figure | median | min - max | repeats | work (one repeat) |", "|---|---|---|---|---|"]
        for f in suite.figures:
            low, high = f.spread
            lines.append(
                f"| {f.name} | {value(f.median, f.unit)} {f.unit} | {value(low, f.unit)} - "
                f"{value(high, f.unit)} | {len(f.values)} | {_work(f.work)} |"
            )
        if suite.checks:
            lines += ["", "Checks:", ""]
            lines += [f"- [{'x' if ok else ' '}] {check}" for check, ok in suite.checks.items()]
        lines.append("")
    return "\n".join(lines)


def kept_notes(path: Path) -> str:
    """The hand-written section of an existing report, from `NOTES_HEADING` on ("" if none)."""
    if not path.exists():
        return ""
    text = path.read_text()
    at = text.find("\n" + NOTES_HEADING + "\n")  # the heading on a line of its own
    return "" if at < 0 else text[at + 1 :]


def write(path: Path, results, machine: dict, command: str, date: str, quick: bool) -> Path:
    """Write the Markdown report to `path` (keeping its notes) and the JSON beside it; the JSON's
    path. Its folder must exist (`marl-bench` checks it before the suites); a `WriteError` names
    the file the file system refused and the cause (a folder gone among them)."""
    notes = kept_notes(path)
    text = markdown(results, machine, command, date, quick)
    write_atomic(path, lambda tmp: tmp.write_text(text + ("\n" + notes if notes else "")))
    data = {
        "date": date,
        "command": command,
        "quick": quick,
        "machine": machine,
        "suites": {s.name: s.to_json() for s in results},
    }
    json_path = path.with_suffix(".json")
    write_atomic(json_path, lambda tmp: tmp.write_text(json.dumps(data, indent=2) + "\n"))
    return json_path
