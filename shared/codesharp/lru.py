"""A bounded, thread-safe map that forgets its least recently used entries, bounded by
entries and, where the values are sized, by bytes: the archive server's rendered answers
(pages render in worker threads while the event loop reads) and each process's verdicts on
certified skill versions (:mod:`codesharp.sharp.certified`)."""

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Any


class LRUCache:
    """At most ``entries`` values and, with ``max_bytes``, at most that many bytes of them
    (``size`` of each value; a value over ``max_bytes`` is not kept); :meth:`get` and
    :meth:`put` mark an entry as used."""

    def __init__(self, entries: int, max_bytes: int | None = None, size: Callable[[Any], int] = len):
        self._items: OrderedDict[Hashable, tuple[Any, int]] = OrderedDict()
        self._entries, self._max_bytes, self._size = entries, max_bytes, size
        self._bytes = 0
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._items)

    @property
    def bytes(self) -> int:
        """The kept values' total size (0 unless ``max_bytes`` is set)."""
        return self._bytes

    def get(self, key: Hashable) -> Any | None:
        """The value stored under ``key`` (now the most recently used), or None."""
        with self._lock:
            found = self._items.get(key)
            if found is None:
                return None
            self._items.move_to_end(key)
            return found[0]

    def put(self, key: Hashable, value: Any) -> None:
        """Store ``value`` under ``key``, evicting the least recently used entries beyond
        the bounds; a value larger than the byte bound alone is not kept."""
        size = self._size(value) if self._max_bytes is not None else 0
        with self._lock:
            if (old := self._items.pop(key, None)) is not None:
                self._bytes -= old[1]
            if self._max_bytes is not None and size > self._max_bytes:
                return
            self._items[key] = (value, size)
            self._bytes += size
            while len(self._items) > self._entries or (self._max_bytes is not None and self._bytes > self._max_bytes):
                self._bytes -= self._items.popitem(last=False)[1][1]
