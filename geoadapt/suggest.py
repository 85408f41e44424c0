""""Did you mean": the closest known name to a mistyped one (:func:`difflib.get_close_matches`), for the CLI's
flags, a spec's keys and the registries' names (target classes, optimisers, tasks)."""

from __future__ import annotations

import difflib
import re
from collections.abc import Iterable

#: How alike a word and a known name must be to be offered (difflib's ratio): ``--optimizer`` / ``--optimiser``
#: and ``serach`` / ``search`` pass, unrelated names do not.
CUTOFF = 0.6


def closest(word: object, known: Iterable[object]) -> str | None:
    """The known name closest to ``word``, or None when none is close (or ``word`` is not text)."""
    if not isinstance(word, str) or not word:
        return None
    names = [str(k) for k in known if str(k) != word]
    matches = difflib.get_close_matches(word, names, n=1, cutoff=CUTOFF)
    return matches[0] if matches else None


def did_you_mean(word: object, known: Iterable[object], quote: bool = True) -> str:
    """``"; did you mean 'cem'?"`` to append to an error about ``word``, or ``""`` when no name is close."""
    match = closest(word, known)
    if match is None:
        return ""
    return f"; did you mean {match!r}?" if quote else f"; did you mean {match}?"


def registry_names(field: str) -> tuple[str, ...]:
    """The registered names a trial field takes: ``target_class`` (:data:`geoadapt.adapters.ADAPTERS`),
    ``optimiser`` (:data:`geoadapt.optim.OPTIMISERS`), ``task`` (:data:`geoadapt.tasks.TASKS`); () for others."""
    if field == "target_class":
        from geoadapt.adapters import ADAPTERS

        return tuple(ADAPTERS)
    if field == "optimiser":
        from geoadapt.optim import OPTIMISERS

        return tuple(OPTIMISERS)
    if field == "task":
        from geoadapt.tasks import TASKS

        return tuple(TASKS)
    return ()


def name_hint(field: str, value: object) -> str:
    """:func:`did_you_mean` for an unknown value of a registry field (``""`` when it is known or nothing is close)."""
    names = registry_names(field)
    if not isinstance(value, str) or value in names or (field == "task" and ":" in value):
        return ""
    return did_you_mean(value, names)


#: "unknown optimiser 'cme' (known: cem, sgd, ...)", "unknown parameter 'fricton' (known: ...)": the one-line
#: errors of the registries and the tasks' parameter models, which :func:`with_hint` completes.
_UNKNOWN = re.compile(r"unknown [\w ]+? '([^']+)' \(known: ([^)]*)\)")
#: "optim.popultion: unknown setting of cem (known: population, ...)": an optimiser's settings.
_UNKNOWN_SETTING = re.compile(r"(\w+): unknown setting of \w+ \(known: ([^)]*)\)")


def with_hint(message: str) -> str:
    """``message`` with "did you mean" appended when it names an unknown value beside its known ones and has none
    yet (errors raised where the known names are listed but not matched)."""
    if "did you mean" in message:
        return message
    found = _UNKNOWN.search(message) or _UNKNOWN_SETTING.search(message)
    if found is None:
        return message
    known = [k.strip() for k in found.group(2).replace(";", ",").split(",")]
    return message + did_you_mean(found.group(1), [k for k in known if k and " " not in k])
