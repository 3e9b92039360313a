"""Disjoint sets over orderable items; the smallest member represents its set (deterministic)."""
from __future__ import annotations

from collections.abc import Iterable
from typing import Any, Generic, Protocol, TypeVar


class _Ordered(Protocol):
    def __lt__(self, other: Any, /) -> bool: ...
    def __hash__(self) -> int: ...


Item = TypeVar("Item", bound=_Ordered)


class UnionFind(Generic[Item]):
    """Union by smallest representative with path halving: the result never depends on union order."""

    def __init__(self, items: Iterable[Item] = ()) -> None:
        self._parent: dict[Item, Item] = {item: item for item in items}

    def find(self, item: Item) -> Item:
        parent = self._parent
        parent.setdefault(item, item)
        while parent[item] != item:
            parent[item] = parent[parent[item]]
            item = parent[item]
        return item

    def union(self, first: Item, second: Item) -> bool:
        """Merge the two sets; False when they were already one."""
        root_a, root_b = self.find(first), self.find(second)
        if root_a == root_b:
            return False
        low, high = (root_a, root_b) if root_a < root_b else (root_b, root_a)
        self._parent[high] = low
        return True

    def groups(self) -> dict[Item, list[Item]]:
        """Representative -> sorted members, for every item seen."""
        out: dict[Item, list[Item]] = {}
        for item in sorted(self._parent):
            out.setdefault(self.find(item), []).append(item)
        return out
