"""One rule for every user-given name that becomes part of a file name or a page: scenario ids, demonstration ids
in file names, dataset locations and cross entries, reward (weights) names. A name is 1 to 100 characters of
letters, digits and ``. _ + - ( )``, beginning with a letter or digit: no path separator, no ``..`` at its start,
nothing a shell, Markdown or HTML reads as markup."""

from __future__ import annotations

import re

from drive_irl.errors import InputError

NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+()-]{0,99}")
"""what a name may be (see the module's docstring)"""
NAME_RULE = "1-100 letters, digits and . _ + - ( ), beginning with a letter or digit"
"""the rule in words, as error messages state it"""


def is_name(name: object) -> bool:
    """Whether ``name`` is a string that satisfies the rule."""
    return isinstance(name, str) and NAME_RE.fullmatch(name) is not None


def check_name(name: object, what: str, path: object | None = None, key: str | None = None) -> str:
    """``name`` itself when it satisfies the rule, else an InputError naming ``what``, the file and the key."""
    if not is_name(name):
        raise InputError(f"{what} {str(name)[:60]!r} is not a valid name ({NAME_RULE})", path, key)
    return str(name)


def safe_name(text: str, fallback: str = "unnamed") -> str:
    """``text`` mapped onto the rule: every other character becomes ``_``, a leading one that may not start a name
    is dropped, the result cut to 100 characters (``fallback`` when nothing is left)."""
    s = re.sub(r"[^A-Za-z0-9._+()-]", "_", text)
    s = re.sub(r"^[^A-Za-z0-9]+", "", s)[:100]
    return s if is_name(s) else fallback
