"""The one exception type a user sees: a clear sentence naming the fix, printed without traceback."""


class CraneError(Exception):
    """A user-facing error: bad input, missing stage, corrupt artifact."""
