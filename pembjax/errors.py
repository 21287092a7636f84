"""The one error type for bad user input, and the reader of user text files (lowest layer: imports
nothing from pembjax).

:class:`UsageError` is a ``ValueError``: library code may raise it for an input outside its allowed
range, and the command-line entry point (:func:`pembjax.cli.main`) turns it into one line
``pembjax <command>: error: <message>`` on stderr and exit status 2, without a traceback. Its message
names the option or parameter, its allowed range (with units) and the value given.
"""

from __future__ import annotations

import re

#: the largest length [m] a user may give (a spacing, width, height or sample side, on the command line or
#: in a data file): lengths beyond a kilometre are typos, not embankments or samples, and areas, disk counts
#: and stresses computed from larger ones overflow (``1e200 ** 2``). Commands with a smaller plausible
#: range (a DEM sample side) check their own, tighter bound.
LENGTH_MAX = 1e3


class UsageError(ValueError):
    """An input (option, parameter, data file) outside its allowed range; the message says which."""


#: the control characters a text data file may not hold (all of C0 but tab, line feed and carriage return)
_CONTROL = re.compile(r"[\x00-\x08\x0b\x0c\x0e-\x1f]")


def read_text_file(path: str, error: type[Exception] = UsageError, what: str = "CSV file") -> str:
    """The text of a user's data file (UTF-8, a byte-order mark dropped), or ``error`` with one line
    naming the file: missing, a folder, unreadable, not UTF-8 text (the byte that is not) or holding a
    control character other than tab, line feed and carriage return."""
    import pathlib

    try:
        raw = pathlib.Path(path).read_bytes()
    except FileNotFoundError:
        raise error(f"{path}: no such file") from None
    except IsADirectoryError:
        raise error(f"{path}: is a folder, not a {what}") from None
    except OSError as e:
        raise error(f"{path}: cannot be read ({e.strerror or e})") from None
    try:
        text = raw.decode("utf-8-sig")  # a UTF-8 byte-order mark (spreadsheet export) is dropped
    except UnicodeDecodeError as e:
        raise error(f"{path}: not a text (UTF-8) {what} (byte {e.start} cannot be decoded)") from None
    bad = _CONTROL.search(text)
    if bad is not None:  # NUL, vertical tab, ...: a binary file, or one no spreadsheet writes
        raise error(f"{path}: not a text {what} (control character {bad.group()!r} at character {bad.start()})")
    return text
