"""Terminal progress of a training run: a rich progress bar, or plain log lines with ``--quiet``.

The bar shows the stage (index, kind), the level, control steps, episodes, the mean return of the
last 10 episodes and the ETA. Its total is the planned number of control steps, or the planned
training seconds when the stages have wall-clock budgets (then it advances with training time).
"""

from __future__ import annotations

import sys
import time
from typing import Any


class ProgressView:
    """Either a rich live bar or plain lines (``quiet``), same calls."""

    def __init__(self, quiet: bool, total: float, by_time: bool, title: str) -> None:
        self.quiet = quiet
        self.by_time = by_time
        self.total = max(float(total), 1e-9)
        self._last_line = 0.0
        self._line_every_s = 10.0
        self._progress = None
        self._task = None
        if not quiet:
            from rich.progress import (
                BarColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._progress = Progress(
                TextColumn("[bold]{task.description}"),
                BarColumn(bar_width=20),
                TextColumn("{task.fields[info]}"),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                refresh_per_second=4,
            )
            self._task = self._progress.add_task(title, total=self.total, info="")
            self._progress.start()
        else:
            self.log(title)

    def log(self, message: str) -> None:
        """A line that is always shown (stage changes, evaluations, checkpoints)."""
        stamp = time.strftime("%H:%M:%S")
        if self._progress is not None:
            self._progress.console.print(f"[dim]{stamp}[/dim] {message}")
        else:
            print(f"{stamp} {message}", flush=True)

    def update(self, done: float, state: dict[str, Any]) -> None:
        """Refresh the bar (``done`` in steps or seconds); quiet mode prints every ~10 s."""
        ret = state.get("recent_return")
        info = (
            f"stage {state['stage']} {state['kind']} L{state['level']} "
            f"step {state['step']} ep {state['episodes']} "
            f"ret {'-' if ret is None else f'{ret:.1f}'}"
        )
        if self._progress is not None:
            self._progress.update(self._task, completed=min(done, self.total), info=info)
            return
        now = time.monotonic()
        if now - self._last_line >= self._line_every_s:
            self._last_line = now
            pct = 100.0 * min(done, self.total) / self.total
            print(f"{time.strftime('%H:%M:%S')} {pct:5.1f}% {info}", flush=True)

    def close(self) -> None:
        if self._progress is not None:
            self._progress.stop()
            self._progress = None
        sys.stdout.flush()
