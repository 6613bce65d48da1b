"""The live view (a Ray Tune callback) and the summary table at the end.

On a terminal the live view redraws a compact table at most once a second: one line per
running (or failed) trial with its status, steps, steps/s and last evaluation return. Without
a terminal (CI logs, pipes) it prints one line per event instead: a trial starts, reports
(at most every 30 s per trial), finishes, fails or is retried.

The summary table is built from the trial folders (trial.json and eval.csv), not from Ray, so
it also lists trials that finished in an earlier invocation.
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ray.tune import Callback

from cprl.sweep.trainable import TRIAL_FILE, aggregate, read_eval, read_record

# Set when Ctrl-C (SIGINT) reached the driver during the Tune run. Tune's own handler ends the
# run gracefully and keeps unfinished trials resumable, but tells nobody; LiveView chains a
# handler in front of it that sets this (a module global: a restored search uses a pickled copy
# of the callback).
INTERRUPTED = threading.Event()


def _chain_sigint() -> None:
    current = signal.getsignal(signal.SIGINT)
    if not callable(current) or getattr(current, "_cprl_chained", False):
        return

    def handler(sig, frame):
        INTERRUPTED.set()
        current(sig, frame)

    handler._cprl_chained = True
    try:
        signal.signal(signal.SIGINT, handler)
    except ValueError:  # not the main thread
        pass


EVENT_EVERY_S = 30.0
REDRAW_EVERY_S = 1.0
MAX_ROWS = 24


def _fmt(value: Any, spec: str) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return format(value, spec)


def _duration(seconds: float) -> str:
    seconds = int(seconds)
    return f"{seconds // 3600:d}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


@dataclass
class _Row:
    name: str
    status: str = "pending"
    steps: int = 0
    sps: float = math.nan
    ret: float = math.nan
    ret_last: float = math.nan
    failures: int = 0
    last_event: float = 0.0
    message: str = ""


class LiveView(Callback):
    """Ray Tune callback printing each trial's status, steps, steps/s and last return."""

    def __init__(self, sweep_name: str, total_steps: int, sweep_dir: str,
                 total_trials: int | None = None):
        self.sweep_name, self.total_steps = sweep_name, total_steps
        self.sweep_dir, self.total_trials = sweep_dir, total_trials
        self._reset()

    def _reset(self) -> None:
        self._rows: dict[str, _Row] = {}
        self._t0 = time.monotonic()
        self._last_draw = 0.0
        self._drawn = 0

    def setup(self, **info) -> None:
        self._reset()

    # Callbacks are pickled with a restored search; keep nothing unpicklable.
    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if not k.startswith("_")}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._reset()

    @property
    def _stream(self):
        return sys.stderr

    def _tty(self) -> bool:
        try:
            return self._stream.isatty()
        except (AttributeError, ValueError):
            return False

    def _row(self, trial) -> _Row:
        row = self._rows.get(trial.trial_id)
        if row is None:
            from cprl.sweep.trainable import trial_from_param

            try:
                name = trial_from_param(trial.config, trial.trial_id)[0].name
            except (KeyError, TypeError, ValueError):
                name = str(trial)
            row = self._rows[trial.trial_id] = _Row(name)
        return row

    def _event(self, row: _Row, text: str) -> None:
        row.last_event = time.monotonic()
        if self._tty():
            return
        elapsed = _duration(time.monotonic() - self._t0)
        self._stream.write(f"[{elapsed}] {row.name}: {text}\n")
        self._stream.flush()

    def _progress_text(self, row: _Row) -> str:
        return (f"step {row.steps:,}/{self.total_steps:,}  {_fmt(row.sps, '.1f')} steps/s  "
                f"return {_fmt(row.ret, '.2f')}  last {_fmt(row.ret_last, '.2f')}")

    def _error_text(self, row: _Row) -> str:
        """The trial's own one-line error from its trial.json (the trainable writes it)."""

        for trial_dir in self._trial_dirs(row.name):
            record = read_record(trial_dir)
            if record and record.get("attempts"):
                return record["attempts"][-1].get("error", "")
        return ""

    def _trial_dirs(self, name: str) -> list[Path]:
        base = Path(self.sweep_dir)
        return [base / name, base / ".groups" / name]

    # --- Tune hooks
    def on_step_begin(self, iteration, trials, **info):
        _chain_sigint()

    def on_trial_start(self, iteration, trials, trial, **info):
        row = self._row(trial)
        row.status = "running"
        self._event(row, "started" + (f" (attempt {row.failures + 1})" if row.failures else ""))

    def on_trial_result(self, iteration, trials, trial, result, **info):
        row = self._row(trial)
        row.status = "running"
        row.steps = int(result.get("steps", row.steps) or 0)
        row.sps = result.get("sps", row.sps)
        row.ret = result.get("return_mean", row.ret)
        row.ret_last = result.get("return_last", row.ret_last)
        if time.monotonic() - row.last_event >= EVENT_EVERY_S and row.steps < self.total_steps:
            self._event(row, self._progress_text(row))

    def on_trial_complete(self, iteration, trials, trial, **info):
        row = self._row(trial)
        early = 0 < row.steps < self.total_steps
        row.status = "stopped" if early else "done"
        self._event(row, ("stopped early by the scheduler  " if early else "finished  ")
                    + self._progress_text(row))

    def on_trial_recover(self, iteration, trials, trial, **info):
        row = self._row(trial)
        row.failures += 1
        row.status = "retry"
        row.message = self._error_text(row)
        self._event(row, f"failed ({row.message or 'see trial.json'}); retrying from its "
                         f"checkpoint")

    def on_trial_error(self, iteration, trials, trial, **info):
        row = self._row(trial)
        row.failures += 1
        row.status = "error"
        row.message = self._error_text(row)
        self._event(row, f"failed for good after {row.failures} attempt(s): "
                         f"{row.message or 'see trial.json'}")

    def on_step_end(self, iteration, trials, **info):
        if not self._tty():
            return
        now = time.monotonic()
        if now - self._last_draw < REDRAW_EVERY_S:
            return
        self._last_draw = now
        self._draw(trials)

    def on_experiment_end(self, trials, **info):
        if self._tty():
            self._draw(trials)

    def _draw(self, trials) -> None:
        for trial in trials:  # trials Tune knows but has not started yet
            row = self._row(trial)
            if trial.status == "PENDING" and row.status not in ("retry",):
                row.status = "pending"
        rows = list(self._rows.values())
        counts: dict[str, int] = {}
        for row in rows:
            counts[row.status] = counts.get(row.status, 0) + 1
        head = (f"{self.sweep_name}  {_duration(time.monotonic() - self._t0)}  "
                + "  ".join(f"{k} {v}" for k, v in sorted(counts.items())))
        shown = [r for r in rows if r.status in ("running", "retry", "error")][:MAX_ROWS]
        width = max([len(r.name) for r in shown] + [10])
        lines = [head] + [f"  {r.name:<{width}}  {r.status:<7}  {self._progress_text(r)}"
                          for r in shown]
        out = ""
        if self._drawn:
            out += f"\x1b[{self._drawn}F\x1b[J"
        out += "\n".join(lines) + "\n"
        self._drawn = len(lines)
        self._stream.write(out)
        self._stream.flush()


# --------------------------------------------------------------------------- summary

@dataclass
class TrialStatus:
    name: str
    status: str  # pending | partial | running | finished | diverged | error | stopped
    steps: int
    total: int
    return_last: float
    attempts: int
    nodes: list[str]
    trial_dir: Path
    run_dirs: list[Path]
    error: str = ""


def trial_status(name: str, trial_dir: Path, run_dirs: list[Path], total: int,
                 live: bool = False) -> TrialStatus:
    """A trial's state from its folder. Not `live` (no sweep is running it): a record still
    saying "running" belongs to a run that was stopped, so it reads "unfinished"."""
    record = read_record(trial_dir) or {}
    rows = [read_eval(d / "eval.csv") for d in run_dirs]
    steps = min((int(r[-1]["step"]) for r in rows if r), default=0) if all(rows) else 0
    if record:
        status = record.get("status", "partial")
        if status == "running" and not live:
            status = "unfinished"
    else:
        status = "partial" if any(d.exists() for d in run_dirs) else "pending"
    attempts = record.get("attempts", [])
    nodes = sorted({a.get("node_ip") or a.get("host") or "?" for a in attempts})
    ret = aggregate(rows, total).get("return_last", math.nan) if all(rows) else math.nan
    error = next((a.get("error", "") for a in reversed(attempts) if a.get("error")), "")
    return TrialStatus(name, status, steps, total, float(ret), len(attempts), nodes,
                       trial_dir, run_dirs, error)


def scan(sweep_dir: Path) -> list[Path]:
    """Every trial folder below a sweep folder (those holding a trial.json)."""
    found = sorted(p.parent for p in sweep_dir.glob(f"*/{TRIAL_FILE}"))
    found += sorted(p.parent for p in sweep_dir.glob(f".groups/*/{TRIAL_FILE}"))
    return found


def summary_table(statuses: list[TrialStatus]) -> str:
    if not statuses:
        return "(no trials)"
    width = max(len(s.name) for s in statuses)
    lines = [f"{'trial':<{width}}  {'status':<8}  {'steps':>19}  {'return_last':>11}  "
             f"{'tries':>5}  node"]
    for s in statuses:
        lines.append(f"{s.name:<{width}}  {s.status:<8}  {s.steps:>9,}/{s.total:<9,}  "
                     f"{_fmt(s.return_last, '11.2f'):>11}  {s.attempts:>5}  "
                     f"{','.join(s.nodes) or '-'}")
    counts: dict[str, int] = {}
    for s in statuses:
        counts[s.status] = counts.get(s.status, 0) + 1
    lines.append(f"{len(statuses)} trials: " + ", ".join(f"{v} {k}" for k, v in counts.items()))
    return "\n".join(lines)
