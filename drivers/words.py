"""An attribute that is one word of an int64 vector that compiled code keeps (by reference)."""

from __future__ import annotations

from operator import attrgetter
from typing import Any


class VectorWord:
    """`obj.<name>` reads and writes word `word` of the vector at `obj.<vector>` (a dotted path:
    "li", "link.lk"), so Python sees what the machine code counts and the other way round."""

    def __init__(self, word: int, vector: str) -> None:
        self.word = int(word)
        self._vector = attrgetter(vector)

    def __get__(self, obj: Any, owner: type | None = None) -> int:
        return int(self._vector(obj)[self.word])

    def __set__(self, obj: Any, value: int) -> None:
        self._vector(obj)[self.word] = value
