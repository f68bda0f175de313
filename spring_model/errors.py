"""Exceptions shared by foamsim packages."""


class InputError(ValueError):
    """Bad user input: the message is one line naming the value and what was expected."""


class ConvergenceError(RuntimeError):
    """A solver stopped without a verified minimum; never returned as an answer."""
