"""Text that came from outside (layout files, the command line) made safe to print.

A layout name such as ``"\\x1b[2J"`` would clear the user's terminal if printed raw, a newline
would break a one-line error message, and a lone surrogate (valid in JSON, not in UTF-8) would
make ``print`` raise. The CLI passes every such string through `printable` where it prints it.
"""

from __future__ import annotations

import unicodedata

#: Unicode categories removed: controls (C0, DEL, C1), format characters (bidirectional
#: overrides, zero-width marks), lone surrogates, and the line / paragraph separators.
STRIPPED_CATEGORIES: frozenset[str] = frozenset({"Cc", "Cf", "Cs", "Zl", "Zp"})


def printable(text: str) -> str:
    """``text`` without the characters a terminal would act on instead of showing.

    Parameters
    ----------
    text : str
        A name or message that may hold characters from an untrusted source.

    Returns
    -------
    str
        ``text`` with every character of `STRIPPED_CATEGORIES` removed (tabs and newlines
        included: what is printed stays on one line).
    """
    if text.isprintable():  # the common case, without a per-character look-up
        return text
    return "".join(ch for ch in text if unicodedata.category(ch) not in STRIPPED_CATEGORIES)
