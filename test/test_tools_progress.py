"""Tests of the progress line shared by cmdf-analyze and cmdf-launch (cmdf_ros.tools.progress)."""

import io

from cmdf_ros.tools import progress
import pytest


class Tty(io.StringIO):
    """A text stream that claims to be a terminal."""

    def isatty(self):
        """Say yes."""
        return True


class Clock:
    """A monotonic clock the test moves by hand."""

    def __init__(self):
        """Start at 1000 s."""
        self.now = 1000.0

    def __call__(self):
        """Return the time."""
        return self.now


@pytest.fixture
def clock(monkeypatch):
    """Replace the clock of the progress module."""
    fake = Clock()
    monkeypatch.setattr(progress.time, 'monotonic', fake)
    return fake


def test_tty_redraws_one_line_when_the_text_changes(clock):
    """On a terminal: carriage return, clear, text; the same text is not drawn again."""
    out = Tty()
    p = progress.Progress(out)
    p.show('a')
    p.show('a')
    p.show('bb')
    assert out.getvalue() == '\r\033[Ka\r\033[Kbb'
    p.close()
    p.close()
    assert out.getvalue().endswith('bb\n') and not out.getvalue().endswith('\n\n')


@pytest.mark.parametrize('stream, options, expected', [
    # On a terminal with an interval, a change within it is skipped.
    (Tty(), {'interval': 0.1}, '\r\033[K1\r\033[K3'),
    # Elsewhere a whole line at most every `period` seconds, no carriage returns.
    (io.StringIO(), {'period': 0.1}, '1\n3\n'),
])
def test_redraws_are_rate_limited(clock, stream, options, expected):
    """Texts at 0, 0.05 and 0.11 s with a limit of 0.1 s: the first and the last are shown."""
    p = progress.Progress(stream, **options)
    for delay, text in ((0.0, '1'), (0.05, '2'), (0.06, '3')):
        clock.now += delay
        p.show(text)
    assert stream.getvalue() == expected
    p.close()
    assert stream.getvalue() == expected + ('\n' if options.get('interval') else '')


@pytest.mark.parametrize('stream, enabled', [(io.StringIO(), True), (Tty(), False)])
def test_silent_without_a_period_or_when_disabled(clock, stream, enabled):
    """No period and no terminal, or disabled: nothing is written."""
    p = progress.Progress(stream, enabled=enabled, period=None if enabled else 1.0)
    p.show('x')
    p.close()
    assert stream.getvalue() == ''


def test_bar_draws_each_percentage_once(clock):
    """cmdf-analyze's bar: label, 30 cells, percentage and count; only when the % moves."""
    out = Tty()
    bar = progress.Bar('mc', stream=out)
    for done in (1, 2, 500, 1000):
        bar(done, 1000)
    bar.close()
    frames = out.getvalue().split('\r\033[K')[1:]
    assert frames == ['mc [' + '.' * 30 + ']   0% (1/1000)',
                      'mc [' + '#' * 15 + '.' * 15 + ']  50% (500/1000)',
                      'mc [' + '#' * 30 + '] 100% (1000/1000)\n']


def test_bar_only_on_a_terminal(clock):
    """The bar writes nothing to a pipe or a file, nor when --no-progress disables it."""
    for stream, enabled in ((io.StringIO(), True), (Tty(), False)):
        bar = progress.Bar('mc', enabled=enabled, stream=stream)
        bar(1, 2)
        bar.close()
        assert stream.getvalue() == ''


def test_step_counter_text_and_rate(clock):
    """cmdf-launch's line: step, total, the rate from the first step on, elapsed time, note."""
    out = io.StringIO()
    p = progress.StepCounter('cmdf-launch', 20, stream=out, period=5.0)
    p.update(0, 'waiting for discovery')
    clock.now += 5.0
    p.update(1)
    clock.now += 2.0
    p.update(5)
    clock.now += 3.0
    p.update(5)     # no new step: the rate stays at 4 steps in 2 s
    assert out.getvalue().splitlines() == [
        'cmdf-launch: step 0/20  0.0 s  (waiting for discovery)',
        'cmdf-launch: step 1/20  5.0 s',
        'cmdf-launch: step 5/20  2.0 steps/s  10.0 s',
    ]


def test_step_counter_unbounded_on_a_tty(clock):
    """Without a total the count stands alone; on a terminal at most 10 redraws a second."""
    out = Tty()
    p = progress.StepCounter('cmdf-launch', 0, stream=out)
    p.update(3)
    clock.now += 0.05
    p.update(4)
    p.close()
    assert out.getvalue() == '\r\033[Kcmdf-launch: step 3  0.0 s\n'
