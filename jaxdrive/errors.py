"""Errors a user can cause, and how the command-line entry points report them.

A user's mistake (a missing checkpoint, an unknown suite, a bad config value)
is a `JaxdriveError` (or another exception class of the project), or a
ValueError / FileNotFoundError that project code raises on purpose with a
message saying what to fix. Entry points run their
`main` through `run`, which prints such an error as one line `error: <message>`
on stderr and exits with status 1; any other exception is a bug and keeps its
traceback, as does every error with `--verbose`.
"""

import os
import sys
import traceback

EXIT_ERROR = 1  # a user error
EXIT_USAGE = 2  # unknown or malformed command-line flags

_PROJECT_PACKAGES = ("jaxdrive", "experiments", "data_pipelines", "benchmarks")
_PROJECT_DIRS = tuple(
    os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), d) + os.sep
    for d in _PROJECT_PACKAGES
)


class JaxdriveError(Exception):
    """An error the user can fix; the message says what was wrong and what is valid."""


class ConfigError(JaxdriveError, ValueError):
    """An experiment config, or its argument, that the project cannot run."""


def is_user_error(error):
    """Is `error` one to print as a line? A JaxdriveError or another class the
    project defines, or a ValueError / FileNotFoundError raised by a `raise`
    statement in project code (not one from a failing expression, a bug)."""
    if isinstance(error, JaxdriveError) or type(error).__module__.split(".")[0] in _PROJECT_PACKAGES:
        return True
    if not isinstance(error, (ValueError, FileNotFoundError)):
        return False
    frames = traceback.extract_tb(error.__traceback__)
    if not frames:
        return False
    last = frames[-1]
    return last.filename.startswith(_PROJECT_DIRS) and (last.line or "").lstrip().startswith("raise")


def message(error):
    """The error's own text, without the exception class or quotes."""
    text = str(error.args[0]) if isinstance(error, KeyError) and error.args else str(error)
    return text or type(error).__name__


def run(main):
    """`absl.app.run(main)`, printing user errors and bad flags as `error: <message>`.

    Adds the flag --verbose (a traceback for every error).
    """
    from absl import app, flags

    if "verbose" not in flags.FLAGS:
        flags.DEFINE_bool("verbose", False, "Print the Python traceback of every error.")

    def parse(argv):
        try:
            return flags.FLAGS(argv)
        except flags.Error as e:
            # A config file's own error (e.g. a bad argument after ':') comes
            # wrapped, with its traceback in the text: print the error itself.
            cause = _user_cause(e)
            if cause is not None and "--verbose" not in argv:
                _print(cause)
                sys.exit(EXIT_ERROR)
            _print(e)
            sys.exit(EXIT_USAGE)

    def guarded(argv):
        try:
            return main(argv)
        except app.UsageError as e:
            if flags.FLAGS.verbose:
                raise
            _print(e)
            sys.exit(EXIT_USAGE)
        except Exception as e:
            if flags.FLAGS.verbose or not is_user_error(e):
                raise
            _print(e)
            sys.exit(EXIT_ERROR)

    app.run(guarded, flags_parser=parse)


def _user_cause(error):
    """The innermost user error in the chain of causes (ml_collections re-raises
    a config file's error as its own type with the traceback in the message)."""
    found, seen = None, set()
    while error is not None and id(error) not in seen:
        seen.add(id(error))
        error = error.__cause__ or error.__context__
        if error is not None and is_user_error(error):
            found = error
    return found


def _print(error):
    print(f"error: {message(error)}", file=sys.stderr, flush=True)
