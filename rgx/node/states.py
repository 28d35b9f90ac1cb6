"""State machines as tables, in the spirit of h11: a core's states and the events that
move it between them are one visible mapping, ``(state, event) -> next state``, and a
move that the table does not hold is a bug (:class:`StateError`), not a silent change.

May import: nothing of rgx.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import TypeVar

S = TypeVar("S", bound=str)

Table = Mapping[tuple[S, str], S]


class StateError(RuntimeError):
    """An event that the state table does not allow in the current state."""


def next_state(table: Mapping[tuple[S, str], S], state: S, event: str) -> S:
    """The state ``event`` leads to from ``state``; :class:`StateError` if none."""
    try:
        return table[(state, event)]
    except KeyError:
        raise StateError(f"event {event!r} is not allowed in state {state!r}") from None


def from_any(states: Iterable[S], event: str, to: S) -> dict[tuple[S, str], S]:
    """Table rows for an event that leads from every one of ``states`` to ``to``."""
    return {(s, event): to for s in states}
