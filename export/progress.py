"""What a training run tells its user while it runs: the timing probe, progress, the time
budget and the end summary.

* Timing probe: after the first :data:`PROBE_STEPS` steps (the first one, with its warm-up
  cost, left out of the mean) one line gives seconds per step, the data set and split
  sizes, the steps the run will make and its ETA.
* Progress: a tqdm bar when stderr is a terminal, else one log line at most every
  :data:`LOG_SECONDS` (no carriage returns in log files).
* Time budget: the run stops before a step that would not end inside the budget (the time
  of one validation kept in reserve) and keeps its best checkpoint; with a budget the
  learning-rate schedule is laid out over the steps the probe says will fit.
* End summary: steps, wall time, best step and its validation scores, per keypoint.
"""

from __future__ import annotations

import logging
import math
import sys
import time
from collections.abc import Sequence
from typing import Any

from tqdm import tqdm

log = logging.getLogger("steptrack.export.train")

PROBE_STEPS = 5
LOG_SECONDS = 30.0


def parse_duration(text: str) -> float:
    """``45m``, ``1h30m``, ``90s``, ``2h`` or a bare number of minutes -> seconds."""
    import re

    t = str(text).strip().lower().replace(" ", "")
    if not t:
        raise ValueError("empty duration")
    if re.fullmatch(r"\d+(\.\d+)?", t):
        return float(t) * 60.0
    parts = re.findall(r"(\d+(?:\.\d+)?)([hms])", t)
    if not parts or "".join(a + b for a, b in parts) != t:
        raise ValueError(f"bad duration {text!r} (use e.g. 45m, 1h30m, 90s)")
    scale = {"h": 3600.0, "m": 60.0, "s": 1.0}
    return sum(float(a) * scale[b] for a, b in parts)


def _fmt_time(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.1f} h"


class Progress:
    """Progress, probe and budget of one :func:`steptrack.export.train.train` call.

    Args:
        start_step: the step training continues from (0 for a new run).
        max_steps: the step to stop at.
        sizes: data set and split sizes for the probe line.
        budget_s: stop after this many seconds (0: no budget), counted from ``t0``.
        quiet: no bar and no progress lines (the logger level decides the rest).
    """

    def __init__(
        self,
        start_step: int,
        max_steps: int,
        sizes: dict[str, Any],
        budget_s: float = 0.0,
        quiet: bool = False,
        t0: float | None = None,
    ) -> None:
        self.t0 = time.perf_counter() if t0 is None else t0
        self.start, self.max_steps = start_step, max_steps
        self.planned = max_steps
        self.sizes = sizes
        self.budget = float(budget_s or 0.0)
        self.quiet = quiet
        self.bar = None
        if not quiet and sys.stderr.isatty():
            self.bar = tqdm(
                total=max_steps, initial=start_step, desc="train", unit="step", dynamic_ncols=True
            )
        self._times: list[float] = []
        self._last = time.perf_counter()
        self._last_line = self._last
        self.step_s = math.nan
        self.val_s = 0.0
        self.stopped_by_budget = False
        self.probe: dict[str, Any] = {}

    # -- per step
    def step_done(self, step: int, loss: float) -> None:
        now = time.perf_counter()
        self._times.append(now - self._last)
        self._last = now
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix(loss=f"{loss:.3f}")
        n = len(self._times)
        if n == min(PROBE_STEPS, self.max_steps - self.start):
            self._probe(step)
        elif n > PROBE_STEPS:
            self.step_s = 0.9 * self.step_s + 0.1 * self._times[-1]
            if self.bar is None and not self.quiet and now - self._last_line >= LOG_SECONDS:
                self._last_line = now
                log.info(
                    "step %d/%d loss %.4f, %.2f s/step, ETA %s",
                    step,
                    self.planned,
                    loss,
                    self.step_s,
                    _fmt_time(self.eta(step)),
                )

    def _probe(self, step: int) -> None:
        t = self._times[1:] if len(self._times) > 1 else self._times
        self.step_s = sum(t) / len(t)
        if self.budget > 0:
            left = self.budget - self.elapsed()
            fit = self.start + len(self._times) + int(max(left, 0.0) / self.step_s)
            self.planned = max(step, min(self.max_steps, fit))
        sz = ", ".join(f"{k} {v}" for k, v in self.sizes.items())
        self.probe = {"s_per_step": self.step_s, "planned_steps": self.planned, **self.sizes}
        line = (
            f"timing: {self.step_s:.2f} s/step; {sz}; {self.planned - step} steps to go, "
            f"ETA {_fmt_time(self.eta(step))}"
        )
        if self.budget > 0:
            line += f" (time budget {_fmt_time(self.budget)}"
            line += (
                f": stops near step {self.planned} of {self.max_steps})"
                if self.planned < self.max_steps
                else ")"
            )
        if self.bar is not None:
            self.bar.write("steptrack: " + line, file=sys.stderr)
        else:
            log.info(line)

    def eta(self, step: int) -> float:
        """Seconds left to :attr:`planned` at the current pace (validations included)."""
        return (self.planned - step) * (self.step_s if math.isfinite(self.step_s) else 0.0)

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    # -- validation and budget
    def validated(self, seconds: float) -> None:
        """Record how long a validation took (kept in reserve by the budget)."""
        self.val_s = max(self.val_s, seconds)
        self._last = time.perf_counter()  # validation is not a step's time

    def over_budget(self) -> bool:
        """True when the next step (plus one validation) would not end inside the budget."""
        if self.budget <= 0:
            return False
        step_s = self.step_s if math.isfinite(self.step_s) else 0.0
        if self.elapsed() + step_s + self.val_s > self.budget:
            self.stopped_by_budget = True
        return self.stopped_by_budget

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def summary_lines(summary: dict[str, Any], keypoints: Sequence[str]) -> list[str]:
    """The end summary of a run as log lines."""
    best = summary.get("best") or {}
    lines = [
        f"done: {summary['steps']} steps in {_fmt_time(summary['wall_s'])}"
        + (" (stopped by the time budget)" if summary.get("stopped_by_budget") else "")
        + (f", {summary['s_per_step']:.2f} s/step" if summary.get("s_per_step") else "")
    ]
    if best:
        lines.append(
            f"best: step {best['step']}: PDJ@0.05 {best['pdj05']:.3f}, "
            f"OKS {best['oks']:.3f}, IoU {best['iou']:.3f} -> {summary['best_checkpoint']}"
        )
        per = best.get("pdj05_per_keypoint") or []
        if per and len(per) == len(keypoints):
            lines.append(
                "best PDJ@0.05 per keypoint: "
                + ", ".join(
                    f"{k} {'-' if v is None else f'{v:.2f}'}" for k, v in zip(keypoints, per)
                )
            )
    last = summary.get("last") or {}
    if last and last.get("step") != best.get("step"):
        lines.append(
            f"last: step {last['step']}: PDJ@0.05 {last['pdj05']:.3f}, "
            f"OKS {last['oks']:.3f}, IoU {last['iou']:.3f}"
        )
    return lines
