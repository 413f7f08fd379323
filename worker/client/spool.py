"""The reporter's outbox: what a run emitted, in order, until the API acknowledged it.

Records (episodes, evaluations, grids) and files (checkpoints, recordings) wait in one
queue in the order the training loop emitted them, so a file goes up only after every
record before it. Files are pinned in a spool folder when queued: the training loop
rewrites them before the API may take them (it can be down for minutes). The training
thread only appends; the sender takes batches and reports them done.
"""

from __future__ import annotations

import collections
import os
import shutil
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from worker.contract.protocol import RESULT_KINDS
from worker.contract.records import Record

#: Queue items that are files uploaded whole (PUT), in order with the records.
FILE_KINDS = ("checkpoint", "recording")


@dataclass
class Item:
    kind: str  # one of RESULT_KINDS or FILE_KINDS
    payload: Any  # a record, or (spooled_path, episode) for files
    superseded: bool = False  # files: a newer one of the same kind is queued behind it


class Outbox:
    """The queue of one run's items, the count taken but not acknowledged, and the spool.

    ``idle`` (a condition on a re-entrant lock) is notified whenever items are acknowledged
    or dropped; ``wake`` tells the sender to send now (a batch is full, a file is queued, a
    flush waits). ``spool_dir`` None: a temporary folder, removed by :meth:`remove`.
    """

    def __init__(self, run_id: int, spool_dir: Path | None, batch_records: int) -> None:
        self._own_spool = spool_dir is None
        self.spool_dir = Path(spool_dir or tempfile.mkdtemp(prefix=f"ugarl-spool-{run_id}-"))
        self.spool_dir.mkdir(parents=True, exist_ok=True)
        self.batch_records = batch_records
        # deque.append/popleft are atomic, so the training thread takes no lock.
        self._queue: collections.deque[Item] = collections.deque()
        self._inflight = 0  # items taken off the queue but not acknowledged yet
        self.wake = threading.Event()
        self.idle = threading.Condition()

    def put(self, item: Item, wake: bool = False) -> None:
        self._queue.append(item)
        # Waking the sender per record would cost the training thread GIL
        # hand-offs; it wakes on its own every batch_seconds.
        if wake or len(self._queue) >= self.batch_records:
            self.wake.set()

    def spool(self, kind: str, path: Path, episode: int) -> Item:
        """Pin ``path`` in the spool folder as the ``kind`` file of ``episode`` (to be queued).

        Checkpoints and recordings are replaced atomically (temp file + rename), so a hard
        link keeps this version's bytes for free; a copy is the fallback across devices.
        Older files of this kind still waiting (API down) are obsolete: this one goes up
        after the same records and more, so their copies leave the disk.
        """
        spooled = self.spool_dir / f"{kind}-{episode:09d}.bin"
        spooled.unlink(missing_ok=True)
        try:
            os.link(path, spooled)
        except OSError:
            tmp = spooled.with_suffix(".tmp")
            shutil.copyfile(path, tmp)
            os.replace(tmp, spooled)
        with self.idle:  # rare (every checkpoint_every episodes), so a lock is fine
            for item in self._queue:
                if item.kind == kind and not item.superseded:
                    item.superseded = True
                    item.payload[0].unlink(missing_ok=True)
        return Item(kind, (spooled, int(episode)))

    def queued(self) -> int:
        return len(self._queue)

    def pending(self) -> int:
        """Items not yet acknowledged: queued or taken."""
        return len(self._queue) + self._inflight

    def take_batch(self, max_records: int, max_grids: int) -> tuple[dict[str, list[Record]], int]:
        """Take records up to the next file (or the request caps); ordered, per kind."""
        batch: dict[str, list[Record]] = {kind: [] for kind in RESULT_KINDS}
        n = 0
        # Under the lock so a flush never sees an item neither queued nor in flight.
        with self.idle:
            while self._queue and n < max_records:
                item = self._queue[0]
                if item.kind in FILE_KINDS:
                    break
                if item.kind == "grids" and len(batch["grids"]) >= max_grids:
                    break
                self._queue.popleft()
                self._inflight += 1
                batch[item.kind].append(item.payload)
                n += 1
        return batch, n

    def take_file(self) -> Item | None:
        """Take the file at the head of the queue, if a file is there."""
        with self.idle:
            if self._queue and self._queue[0].kind in FILE_KINDS:
                self._inflight += 1
                return self._queue.popleft()
        return None

    def done(self, n: int) -> None:
        """``n`` taken items were acknowledged (or given up)."""
        with self.idle:
            self._inflight -= n
            self.idle.notify_all()

    def drop(self) -> None:
        """Forget everything queued or taken (the API refuses the run's records for good)."""
        with self.idle:
            self._queue.clear()
            self._inflight = 0
            self.idle.notify_all()

    def notify(self) -> None:
        with self.idle:
            self.idle.notify_all()

    def remove(self) -> None:
        """Remove the spool folder if it is a temporary one of this outbox."""
        if self._own_spool:
            shutil.rmtree(self.spool_dir, ignore_errors=True)
