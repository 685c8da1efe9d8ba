"""The named values on the wire: counters, levels, health bits, stats, roles, steady keys."""

COUNTER_NAMES = ('rounds', 'dropped', 'duplicate', 'stale', 'future', 'mixed', 'foreign',
                 'malformed', 'degraded', 'superseded', 'late', 'empty', 'forged')
"""
Per-sensor protocol counters, in the order of the ``counters`` segment of an estimate.

rounds: consensus rounds mixed. dropped: in-neighbour messages (or measurements) that never
came, replaced at the round deadline. duplicate: a second message for the same (step, round,
sender). stale: a message for a round (or a measurement for a step) already done. future:
messages that came early for a later round or step and were buffered (normal, not a fault).
mixed: a round whose buffered pairs carried another (step, round) than the one being mixed
(refused; impossible unless the buffering is broken). foreign: a sender that is not an
in-neighbour, a round >= L, or a step implausibly far ahead. malformed: messages that failed
to decode. degraded: rounds completed at the deadline without every in-neighbour.
Time-triggered steps only: superseded: measurements replaced by a later one of the same
window (normal for a driver faster than the period, not a fault); late: measurements that
came after their step had started (the transport delay exceeded the allowance); empty:
windows without any measurement (the step ran with U = 0, V = 0). forged: messages whose
authentication tag was missing or wrong (codec.auth; dropped unread).
"""

FAULT_COUNTERS = tuple(c for c in COUNTER_NAMES if c not in ('rounds', 'future', 'superseded'))
"""The counters that stay zero in normal operation."""

OK, WARN, ERROR = 0, 1, 2
"""Diagnostic levels, as in diagnostic_msgs/DiagnosticStatus (and ``indices.stats.level``)."""

LEVEL_NAMES = ('OK', 'WARN', 'ERROR')
"""The names of the levels OK, WARN, ERROR, by level."""

HEALTH_BITS = ('not finite', 'lost symmetry', 'not positive definite', 'growing without bound')
"""Bits of the ``health`` value a sensor sends with its estimate (bit 0 first; 0 = ok)."""

HEALTH_CODES = {
    'not_finite': 'not finite',
    # A matrix that is not square cannot be checked at all: as bad as one that is not finite.
    'not_square': 'not finite',
    'asymmetric': 'lost symmetry',
    'not_positive_definite': 'not positive definite',
    'unbounded': 'growing without bound',
}
"""The `HEALTH_BITS` entry of each problem code of core.health (``Health.codes``)."""

_CODE_MASKS = {code: 1 << HEALTH_BITS.index(bit) for code, bit in HEALTH_CODES.items()}


def health_bits(codes):
    """
    Return the ``health`` bit mask of core.health problem codes (0 for none).

    `codes` is an iterable of `HEALTH_CODES` keys, e.g. ``check_covariance(P).codes``; an
    unknown code raises ValueError, so a new kind of problem cannot go unreported.
    """
    bits = 0
    for code in codes:
        try:
            bits |= _CODE_MASKS[code]
        except KeyError:
            raise ValueError(f'unknown health code {code!r} (known: '
                             f'{", ".join(HEALTH_CODES)})') from None
    return bits


def health_text(bits):
    """Return the problems of a ``health`` bit mask joined by ', ' ('' for 0)."""
    return ', '.join(name for b, name in enumerate(HEALTH_BITS) if int(bits) >> b & 1)


STATS_NAMES = ('sigma_f_rel_err', 'sq_err', 'mse', 'nees', 'nees_t', 'level')
"""Order of the values in the ``stats`` segment of an ``indices`` message."""

ROLE_SENSOR = 1
"""``ready.role`` of a sensor (its sender is its id)."""

ROLE_MONITOR = 2
"""``ready.role`` of the monitor (its sender is 0)."""

STEADY_KEYS = ('sigma_prior', 'sigma', 'sigma_f_prior', 'sigma_f', 'sigma_t_prior', 'sigma_t')
"""The (N, n, n) matrix segments of a ``steady`` message, in order (then ``trace_bound``)."""
