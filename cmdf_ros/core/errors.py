"""Exceptions shared by the core modules and the tools."""


class ScenarioError(ValueError):
    """
    A scenario file or dict that cannot be used.

    The message is always ``'<field>: <problem>'``, for example
    ``"sensors[2].R: not symmetric (...)"``, so tools can print it as it is.
    ``field`` is the dotted path of the offending field; for problems with the file
    itself (unreadable, bad YAML) it is the file path. ``source`` is the file path
    or ``'<dict>'`` once the error has left ``parse_scenario``, else None.
    """

    def __init__(self, field, problem):
        """Store the field path and the problem; the message joins them."""
        super().__init__(f'{field}: {problem}')
        self.field = field
        self.problem = problem
        self.source = None

    def __reduce__(self):
        """Pickle with both arguments (the default would pass only the message)."""
        return (_rebuild_scenario_error, (self.field, self.problem, self.source))


def _rebuild_scenario_error(field, problem, source):
    err = ScenarioError(field, problem)
    err.source = source
    return err


class NotStabilisableError(ValueError):
    """A steady state does not exist (the stabilisability assumption fails)."""


def one_line(text):
    """
    Return `text` (a string or an exception) as one line of an error or warning message.

    Its non-blank lines are joined by single spaces, so nothing is lost when a message that
    spans lines (a YAML parser's, an OS error's) is printed after a program prefix; an
    exception without a message is shown by its class name.
    """
    joined = ' '.join(line.strip() for line in str(text).splitlines() if line.strip())
    if not joined and isinstance(text, BaseException):
        return type(text).__name__
    return joined
