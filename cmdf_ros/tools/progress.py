"""
Progress on stderr for the tools: one line redrawn in place on a terminal.

`Progress` decides when and how a line is shown: on a terminal it redraws one line (at most
every `interval` seconds, and only when the text changed); elsewhere, e.g. a log file or a
test's pipe, it prints a whole line every `period` seconds, or nothing when `period` is None,
so that redirected output holds no carriage returns. What the line says is up to the tool:
`Bar` is cmdf-analyze montecarlo's bar, `StepCounter` cmdf-launch's step count and rate.
"""

import math
import sys
import time


class Progress:
    """One progress line on a stream: redrawn on a terminal, periodic lines elsewhere."""

    def __init__(self, stream=None, enabled=True, period=None, interval=0.0):
        """Write to `stream` (default stderr); `enabled` False writes nothing at all."""
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled
        self.tty = enabled and hasattr(self.stream, 'isatty') and self.stream.isatty()
        self.period = period
        self.interval = interval
        self._shown_at = -math.inf
        self._drawn = None

    def show(self, text):
        """Show `text` now, if it is due (see the class)."""
        now = time.monotonic()
        if self.tty:
            if text != self._drawn and now - self._shown_at >= self.interval:
                # \033[K clears what a longer earlier text left at the end of the line.
                self.stream.write('\r\033[K' + text)
                self.stream.flush()
                self._shown_at, self._drawn = now, text
        elif self.enabled and self.period is not None and now - self._shown_at >= self.period:
            self.stream.write(text + '\n')
            self.stream.flush()
            self._shown_at = now

    def close(self):
        """End the redrawn line, so that what follows starts on a line of its own."""
        if self.tty and self._drawn is not None:
            self.stream.write('\n')
            self.stream.flush()
            self._drawn = None


class Bar(Progress):
    """A percentage bar, drawn only on a terminal: `progress(done, total)` callbacks."""

    WIDTH = 30

    def __init__(self, label, enabled=True, stream=None):
        """Draw `label` and the bar on `stream` (default stderr) if it is a tty and `enabled`."""
        super().__init__(stream, enabled)
        self.label = label
        self._pct = -1

    def __call__(self, done, total):
        """Show done/total (redrawn only when the percentage changes)."""
        pct = int(100 * done / total) if total else 100
        if pct == self._pct:
            return
        self._pct = pct
        fill = self.WIDTH * pct // 100
        self.show(f'{self.label} [{"#" * fill}{"." * (self.WIDTH - fill)}] '
                  f'{pct:3d}% ({done}/{total})')


class StepCounter(Progress):
    """Steps done of a total, with the rate: at most 10 redraws a second, or a line per period."""

    def __init__(self, prog, total, stream=None, period=5.0):
        """Count against `total` steps (0 = unbounded); lines start with `prog`."""
        super().__init__(stream, period=period, interval=0.1)
        self.prog = prog
        self.total = total
        self._started = time.monotonic()
        self._first_step = None
        self._last_done = 0
        self._last_change = self._started

    def update(self, done, note=''):
        """Show `done` steps, and `note` in parentheses when given."""
        now = time.monotonic()
        if done and self._first_step is None:
            self._first_step = (now, done)
        if done != self._last_done:
            self._last_done, self._last_change = done, now
        rate = ''
        if self._first_step and done > self._first_step[1]:
            # Up to the latest step, so the figure stays put while the children exit.
            t0, d0 = self._first_step
            rate = f'  {(done - d0) / max(self._last_change - t0, 1e-9):.1f} steps/s'
        total = f'/{self.total}' if self.total else ''
        text = f'{self.prog}: step {done}{total}{rate}  {now - self._started:.1f} s'
        self.show(text + (f'  ({note})' if note else ''))
