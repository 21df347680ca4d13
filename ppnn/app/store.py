"""A small thread-safe LRU store for expensive shared objects (no Streamlit import).

Used for evaluations, whose construction reports progress to the page: Streamlit's
own caches record and replay elements created inside a cached function, which a
progress bar owned by the page cannot survive. The app keeps one store per
process (via ``st.cache_resource``) and bounds it by ``max_items``.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Any

__all__ = ["BoundedStore"]


class BoundedStore:
    """LRU mapping with at most ``max_items`` entries; values are shared, never copied."""

    def __init__(self, max_items: int) -> None:
        if max_items < 1:
            raise ValueError(f"BoundedStore.max_items: expected >= 1, found {max_items}")
        self.max_items = int(max_items)
        self._items: OrderedDict[Hashable, Any] = OrderedDict()
        self._lock = threading.Lock()

    def __contains__(self, key: Hashable) -> bool:
        with self._lock:
            return key in self._items

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)

    def get(self, key: Hashable, default: Any = None) -> Any:
        with self._lock:
            if key not in self._items:
                return default
            self._items.move_to_end(key)
            return self._items[key]

    def put(self, key: Hashable, value: Any) -> Any:
        with self._lock:
            self._items[key] = value
            self._items.move_to_end(key)
            while len(self._items) > self.max_items:
                self._items.popitem(last=False)
        return value

    def get_or_create(self, key: Hashable, factory: Callable[[], Any]) -> Any:
        """The stored value, or ``factory()`` stored (computed outside the lock)."""
        sentinel = object()
        value = self.get(key, sentinel)
        if value is sentinel:
            value = self.put(key, factory())
        return value

    def clear(self) -> None:
        with self._lock:
            self._items.clear()
