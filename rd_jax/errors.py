"""The error types of the library, below every other module, and `plural`, which every message
that counts things uses.

A UserError is bad input from the user (a missing or malformed file, an impossible setting):
its message names what is wrong in one line. The API raises them; the command line prints the
message as one `error:` line and exits with status 2.
"""


class UserError(Exception):
    """Bad input from the user: printed as one clear line, exit status 2, no traceback."""


class ArgumentError(UserError, ValueError):
    """An argument a public function cannot take; the message names the argument, what it got
    and what it takes."""


class Note(UserWarning):
    """A note for the user, not a problem (such as the style a song dances in when its own is
    not available); the command line prints it as one `note:` line."""


class DataError(UserError, ValueError):
    """A data file is missing, unreadable or malformed; the message names the file."""


class ExportError(UserError, ValueError):
    """Bad input to an output writer or reader; the message names the file and the problem."""


class ConfigError(UserError, ValueError):
    """An impossible setting of a config (a value out of its range, an unknown name, a combination
    that cannot work); the message names the setting, what it got and what it takes."""


class CheckpointError(UserError):
    """No usable checkpoint, or one that belongs to a different config."""


class TorchCheckpointError(UserError, ValueError):
    """A PyTorch checkpoint file is missing, unreadable, unsafe or not a state_dict; names the file."""


def plural(count, noun: str, plural_noun: str | None = None) -> str:
    """`count` things as a message says them: plural(1, "frame") == "1 frame",
    plural(40, "frame") == "40 frames", plural(1.5, "second") == "1.5 seconds";
    `plural_noun` where the plural is not noun + "s" (plural(2, "process", "processes"))."""
    number = f"{int(count)}" if float(count).is_integer() else f"{float(count):g}"
    return f"{number} {noun if count == 1 else plural_noun or noun + 's'}"
