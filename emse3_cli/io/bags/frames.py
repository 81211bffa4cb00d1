"""A bag's stereo frames: left and right messages paired by header stamp (:func:`pair_stamps`),
streamed one frame at a time by :class:`BagFrames` (package docstring: :mod:`emse3_cli.io.bags`).
"""
from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from ...errors import FrameUnreadable, UserError
from ...errors import shown as _shown
from .decode import decode_image
from .reader import bad_bag, open_reader, read_errors

__all__ = ["pair_stamps", "BagFrames"]


def pair_stamps(left_ns: np.ndarray, right_ns: np.ndarray, tol_ns: int) -> np.ndarray:
    """Mutual-nearest pairs of left and right stamps within ``tol_ns``.

    Parameters
    ----------
    left_ns, right_ns : array, shape (L,), (R,), int64   header stamps, ns, in message order
    tol_ns : int   largest accepted difference, ns

    Returns
    -------
    array, shape (M, 2), int64   (left index, right index) of each pair, by left stamp
    """
    L, R = np.asarray(left_ns, np.int64), np.asarray(right_ns, np.int64)
    if L.size == 0 or R.size == 0:
        return np.zeros((0, 2), np.int64)
    ro = np.argsort(R, kind="stable")
    Rs = R[ro]

    def nearest(x, s):
        j = np.clip(np.searchsorted(s, x), 1, max(len(s) - 1, 1))
        j0 = np.clip(j - 1, 0, len(s) - 1)
        j1 = np.clip(j, 0, len(s) - 1)
        return np.where(np.abs(x - s[j0]) <= np.abs(s[j1] - x), j0, j1)

    jr = nearest(L, Rs)                        # index into Rs
    lo = np.argsort(L, kind="stable")
    Ls = L[lo]
    back = lo[nearest(Rs[jr], Ls)]             # nearest left of that right
    ok = (back == np.arange(L.size)) & (np.abs(L - Rs[jr]) <= tol_ns)
    li = np.flatnonzero(ok)
    pairs = np.stack([li, ro[jr[li]]], axis=1)
    return pairs[np.argsort(L[li], kind="stable")]


class BagFrames:
    """Stereo frames streamed from a bag (see the package docstring, :mod:`emse3_cli.io.bags`).

    Parameters
    ----------
    path : Path   the bag
    topics : (left, right)   image topic names
    types : (left, right)   their message types
    log_ns : (array (L,), array (R,)), int64   each topic's messages' log times, in bag order
    pairs : array, shape (N, 2), int64   (left message index, right message index) of frame k
    """

    kind = "rosbag"

    def __init__(self, path: Path, topics: tuple[str, str], types: tuple[str, str],
                 log_ns: tuple[np.ndarray, np.ndarray], pairs: np.ndarray) -> None:
        self.path = Path(path)
        self.topics = tuple(topics)
        self.types = tuple(types)
        self.log_ns = tuple(np.asarray(a, np.int64) for a in log_ns)
        self.pairs = np.asarray(pairs, np.int64)
        # message index -> frame, -1 for unpaired messages
        self._frame_of = []
        for side in (0, 1):
            f = np.full(len(self.log_ns[side]), -1, np.int64)
            f[self.pairs[:, side]] = np.arange(len(self.pairs))
            self._frame_of.append(f)
        self._lock = threading.Lock()
        self._reader = None
        self._owner = None        # the thread that opened the reader (sqlite3 is per thread)
        self._it = None
        self._next = -1           # the frame the open iterator yields next
        self._pending: dict[int, list] = {}
        self._counts = [0, 0]     # message index of the next message of each topic

    def __len__(self) -> int:
        return len(self.pairs)

    def frame_name(self, i: int, side: str = "left") -> str:
        s = 0 if side == "left" else 1
        return f"{_shown(self.path)}: {self.topics[s]} message {int(self.pairs[i, s])}"

    def close(self) -> None:
        with self._lock:
            self._close()

    def _close(self) -> None:
        if self._reader is not None:
            try:
                self._reader.close()
            except Exception:
                pass
        self._reader, self._it, self._owner, self._next = None, None, None, -1
        self._pending = {}

    def __getstate__(self):       # picklable (no open reader)
        d = self.__dict__.copy()
        d.update(_lock=None, open_reader=None, _owner=None, _it=None, _next=-1, _pending={})
        return d

    def __setstate__(self, d) -> None:
        self.__dict__.update(d)
        self._lock = threading.Lock()

    def _seek(self, i: int) -> None:
        if self._reader is None or self._owner != threading.get_ident():
            self._close()
            try:
                self._reader = open_reader(self.path)
            except read_errors() as e:
                raise bad_bag(self.path, e) from None
            self._owner = threading.get_ident()
        conns = [c for c in self._reader.connections if c.topic in self.topics]
        a, b = self.pairs[i]
        start = int(min(self.log_ns[0][a], self.log_ns[1][b]))
        self._it = self._reader.messages(connections=conns, start=start)
        self._counts = [int(np.searchsorted(self.log_ns[s], start, "left")) for s in (0, 1)]
        self._pending = {}
        self._next = i

    def _step(self, i: int) -> None:
        """Take the next message; decode it into ``_pending`` when it belongs to frame >= i."""
        topic = None
        try:
            conn, _t, raw = next(self._it)
            topic = conn.topic
        except StopIteration:
            raise UserError(f"{_shown(self.path)}: frame {i} ended before its images on "
                            f"{self.topics[0]} and {self.topics[1]} (the bag changed since it "
                            "was opened?); open it again") from None
        except read_errors() as e:
            raise bad_bag(self.path, e, topic) from None
        s = 0 if topic == self.topics[0] else 1
        k = self._counts[s]
        self._counts[s] += 1
        fr = int(self._frame_of[s][k]) if k < len(self._frame_of[s]) else -1
        if fr < i:
            return
        where = f"{_shown(self.path)}: {topic} message {k}"
        try:    # a damaged message is frame fr's problem alone: kept, raised when fr is read
            msg = self._reader.deserialize(raw, conn.msgtype)
            img = decode_image(msg, conn.msgtype, where)
        except UserError as e:
            img = FrameUnreadable(str(e))
        except read_errors() as e:
            img = FrameUnreadable(f"{where}: the message does not deserialize ("
                                  f"{str(e).strip()[:120] or type(e).__name__}; the bag is "
                                  "damaged there; re-record or copy it again)")
        self._pending.setdefault(fr, [None, None])[s] = img

    def read(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        with self._lock:
            if self._it is None or self._next != i or self._owner != threading.get_ident():
                self._seek(i)
            try:
                while not (i in self._pending and all(x is not None for x in self._pending[i])):
                    self._step(i)
            except UserError:
                self._close()
                raise
            left, right = self._pending.pop(i)
            self._next = i + 1
        for img in (left, right):
            if isinstance(img, FrameUnreadable):
                raise img
        return left, right
