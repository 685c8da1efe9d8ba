"""The monitor's /diagnostics message: one DiagnosticStatus per sensor, and the network's."""

from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue
import numpy as np

_LEVEL_BYTES = (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR)


def level_byte(level):
    """Return the DiagnosticStatus level of a codec level (0, 1, 2), None meaning STALE."""
    return DiagnosticStatus.STALE if level is None else _LEVEL_BYTES[level]


def text(value):
    """Format a diagnostic value: integers as such, floats with 6 significant digits."""
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    return f'{float(value):.6g}'


def status(level, name, message, hardware_id, values):
    """Return one DiagnosticStatus; `values` {key: number}."""
    return DiagnosticStatus(level=level_byte(level), name=name, message=message,
                            hardware_id=hardware_id,
                            values=[KeyValue(key=key, value=text(v)) for key, v in
                                    values.items()])


def array(stamp, prefix, statuses, identification=None):
    """
    Return the DiagnosticArray of protocol.reporting `Status` entries (``prefix/sensor_<i>``).

    `identification` (level, message, values) of protocol.datacheck, when on, is added as
    ``prefix/identification``.
    """
    out = DiagnosticArray()
    out.header.stamp = stamp
    out.status = [status(st.level, f'{prefix}/sensor_{st.id}', st.message, f'sensor_{st.id}',
                         st.values) for st in statuses]
    if identification is not None:
        level, message, values = identification
        out.status.append(status(level, f'{prefix}/identification', message, 'network',
                                 values))
    return out
