"""The one exception type a user's mistake raises; the CLI prints it on one line and exits 2."""


class UserError(Exception):
    """A mistake in a user's input (file, flag or value), described in one line.

    The message names where the mistake is (file, field or flag) and what would be allowed.
    """
