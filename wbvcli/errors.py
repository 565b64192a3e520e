"""How a user's mistake becomes one line and exit status 2.

Packages must not import the CLI (``model/`` imports nothing of the project), so the contract is
a marker, not a base class: any exception whose class has ``user_error = True`` is a mistake in
what the user gave (a file, a field, an argument). Its ``str()`` is one line naming the field and
the reason. The CLI prints ``wbv: error: <message>`` and exits 2. Anything else is a bug and keeps
its traceback.
"""


class UserInputError(ValueError):
    """A mistake in a command-line argument found by the CLI itself."""

    user_error = True


def is_user_error(exc: BaseException) -> bool:
    return bool(getattr(type(exc), "user_error", False))
