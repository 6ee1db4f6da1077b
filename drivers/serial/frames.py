"""What a stream parser hands the driver, and the shared line-splitting machinery.

Every parser takes raw byte chunks as they come off the port (any split, any
garbage), keeps the partial tail for the next chunk, counts what did not parse
in ``malformed`` and returns :class:`Parsed` arrays. Text parsers also pass
through the station's parameter-protocol lines (``$P...``) that share the port,
with their position in the sample stream so the driver can apply parameter
changes at the exact sample where the device applied them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from drivers.serial.station_protocol import is_protocol_line

NEWLINE, CR, DOLLAR, COMMA, STAR = 10, 13, 36, 44, 42

#: hex digit value per byte, -1 for non-hex bytes
HEX_VALUE = np.full(256, -1, dtype=np.int16)
for _i, _c in enumerate(b"0123456789ABCDEF"):
    HEX_VALUE[_c] = _i
for _i, _c in enumerate(b"abcdef"):
    HEX_VALUE[_c] = 10 + _i


def charset(allowed: bytes) -> np.ndarray:
    """Lookup table (256,) bool: True for the bytes in ``allowed``."""
    table = np.zeros(256, dtype=bool)
    table[np.frombuffer(allowed, np.uint8)] = True
    return table


#: bytes a decimal number list may hold (no nan/inf: non-finite values are bad samples)
NUMERIC = b"0123456789+-.eE, "


@dataclass
class Parsed:
    """Samples decoded from one or more chunks.

    Attributes:
        t: (n,) float64 device time in seconds as sent (may wrap; NaN where the
            format carries no time for that sample).
        k: (n,) int64 slot counter: one per sample the device sent, good or bad,
            since the parser was made (stamps formats without time at a known rate).
        accel: (n, 3) float64 m/s² as the device sent it (possibly corrected by it).
        gyro: (n, 3) float64 rad/s.
        temp: (n,) float64 °C or None.
        malformed: lines/frames that did not parse.
        replies: parameter-protocol lines with the number of samples before each.
    """

    t: np.ndarray
    k: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    temp: np.ndarray | None = None
    malformed: int = 0
    replies: list[tuple[int, bytes]] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @staticmethod
    def empty(malformed: int = 0, with_temp: bool = False) -> Parsed:
        return Parsed(
            np.empty(0),
            np.empty(0, np.int64),
            np.empty((0, 3)),
            np.empty((0, 3)),
            np.empty(0) if with_temp else None,
            malformed,
        )

    @staticmethod
    def concat(parts: list[Parsed]) -> Parsed:
        """Join in order, shifting each reply's sample position."""
        if not parts:
            return Parsed.empty()
        replies: list[tuple[int, bytes]] = []
        offset = 0
        for p in parts:
            replies.extend((offset + i, line) for i, line in p.replies)
            offset += len(p)
        temps = [p.temp for p in parts]
        return Parsed(
            np.concatenate([p.t for p in parts]),
            np.concatenate([p.k for p in parts]),
            np.concatenate([p.accel for p in parts]),
            np.concatenate([p.gyro for p in parts]),
            None if any(x is None for x in temps) else np.concatenate(temps),
            sum(p.malformed for p in parts),
            replies,
        )


@dataclass
class Lines:
    """Complete lines of a block, located in one byte array (no copies per line).

    ``starts``/``ends`` (m,) index ``arr``: a line is ``arr[start:end]`` without
    its CR/LF, starting at its last ``$`` when it holds one (so a line that
    follows garbage without a newline is still found). ``segs`` (m,): where the
    line's newline-delimited segment began (before any garbage or torn line
    that ``starts`` skipped), so that a parser can count what was lost there.
    """

    arr: np.ndarray
    starts: np.ndarray
    ends: np.ndarray
    segs: np.ndarray | None = None

    @classmethod
    def split(cls, block: bytes) -> Lines:
        arr = np.frombuffer(block, np.uint8)
        nl = np.flatnonzero(arr == NEWLINE)
        starts = np.concatenate(([0], nl[:-1] + 1)) if nl.size else np.empty(0, np.int64)
        ends = nl.copy()
        has_cr = (ends > starts) & (arr[np.maximum(ends - 1, 0)] == CR)
        ends = ends - has_cr
        segs = starts
        dollars = np.flatnonzero(arr == DOLLAR)
        if dollars.size:
            j = np.searchsorted(dollars, ends) - 1
            cand = dollars[np.maximum(j, 0)]
            starts = np.where((j >= 0) & (cand >= starts), cand, starts)
        keep = ends > segs
        return cls(arr, starts[keep], ends[keep], segs[keep])

    def __len__(self) -> int:
        return int(self.starts.shape[0])

    def prefix_count(self, mask: np.ndarray) -> np.ndarray:
        """(len(arr)+1,) running count of ``mask``: count in [s, e) = P[e] - P[s]."""
        out = np.zeros(self.arr.shape[0] + 1, np.int64)
        np.cumsum(mask, out=out[1:])
        return out

    def xor_between(self, s: np.ndarray, e: np.ndarray) -> np.ndarray:
        """XOR of arr[s:e] for each pair (vectorised with a prefix XOR)."""
        px = np.zeros(self.arr.shape[0] + 1, np.uint8)
        np.bitwise_xor.accumulate(self.arr, out=px[1:])
        return px[e] ^ px[s]

    def starts_with(self, prefix: bytes) -> np.ndarray:
        """(m,) bool: the line begins with ``prefix``."""
        n = len(prefix)
        ok = (self.ends - self.starts) >= n
        if not ok.any():
            return ok
        idx = np.minimum(self.starts[:, None] + np.arange(n), self.arr.shape[0] - 1)
        return ok & np.all(self.arr[idx] == np.frombuffer(prefix, np.uint8), axis=1)

    def extract(self, s: np.ndarray, e: np.ndarray, sep: int = COMMA) -> bytes:
        """The bytes arr[s:e] of each selected line joined by ``sep`` (one copy)."""
        n = self.arr.shape[0]
        if s.size == 0:
            return b""
        # mark [s, e) plus the separator slot at e (e < n always: a newline follows)
        d = np.zeros(n + 1, np.int64)
        d[s] += 1  # starts are distinct, and so are ends
        d[np.minimum(e + 1, n)] -= 1
        keep = np.cumsum(d[:n]) > 0
        out = self.arr.copy()
        out[np.minimum(e, n - 1)] = sep
        return out[keep].tobytes()

    def line(self, i: int) -> bytes:
        return self.arr[self.starts[i] : self.ends[i]].tobytes()


def checksum_lines(bodies: list[bytes]) -> bytes:
    """``$BODY*CS\\r\\n`` lines for each body, the XOR checksums computed in one pass."""
    if not bodies:
        return b""
    joined = b"".join(bodies)
    arr = np.frombuffer(joined, np.uint8)
    lengths = np.fromiter((len(b) for b in bodies), np.int64, len(bodies))
    ends = np.cumsum(lengths)
    px = np.zeros(arr.shape[0] + 1, np.uint8)
    np.bitwise_xor.accumulate(arr, out=px[1:])
    cs = px[ends] ^ px[ends - lengths]
    return b"".join(b"$%s*%02X\r\n" % pair for pair in zip(bodies, cs.tolist(), strict=True))


class LineParser:
    """Base of the text formats: splits chunks into lines, keeps the tail,
    routes ``$P`` protocol lines, and lets the subclass decode data lines in bulk."""

    #: a line longer than this without a newline is garbage (dropped, counted)
    max_line = 4096

    def __init__(self) -> None:
        self._tail = b""
        self._slot = 0  # data lines seen (good or bad): the sample counter
        #: a new connection starts anywhere in a line: drop the bytes before the first
        #: newline (a CSV row torn there can parse as a wrong sample; set by the driver)
        self.resync = False

    def feed(self, chunk: bytes) -> Parsed:
        """Decode the complete lines in ``self tail + chunk``; keep the rest."""
        buf = self._tail + chunk if self._tail else chunk
        if self.resync:
            first = buf.find(b"\n")
            if first < 0:
                self._tail = buf[-self.max_line :]
                return Parsed.empty(0, self.has_temp)
            buf, self.resync = buf[first + 1 :], False
        last = buf.rfind(b"\n")
        malformed = 0
        if last < 0:
            self._tail = buf
            if len(buf) > self.max_line:
                self._tail = b""
                malformed = 1
            return Parsed.empty(malformed, self.has_temp)
        block, self._tail = buf[: last + 1], buf[last + 1 :]
        if len(self._tail) > self.max_line:
            self._tail, malformed = b"", 1
        if b"$P" not in block:
            out = self._decode(Lines.split(block))
            out.malformed += malformed
            return out
        return self._feed_mixed(block, malformed)

    def _feed_mixed(self, block: bytes, malformed: int) -> Parsed:
        """Slow path (only chunks holding protocol replies): data runs between replies."""
        parts: list[Parsed] = []
        run: list[bytes] = []
        for raw in block.split(b"\n"):
            j = raw.rfind(b"$")
            if j >= 0 and is_protocol_line(raw[j:]):
                if run:
                    parts.append(self._decode(Lines.split(b"\n".join(run) + b"\n")))
                    run = []
                if j > 0 and raw[:j].strip():
                    malformed += 1  # garbage before the reply on the same line
                    self._slot += self._junk_slots(raw[:j])  # a torn sample lost there
                parts.append(Parsed.empty(0, self.has_temp))
                parts[-1].replies.append((0, raw[j:].strip()))
            elif raw.strip():
                run.append(raw)
        if run:
            parts.append(self._decode(Lines.split(b"\n".join(run) + b"\n")))
        out = Parsed.concat(parts) if parts else Parsed.empty(0, self.has_temp)
        out.malformed += malformed
        return out

    has_temp: bool = False

    def _decode(self, lines: Lines) -> Parsed:
        raise NotImplementedError

    def _junk_slots(self, junk: bytes) -> int:
        """Samples the device sent whose remains are ``junk`` (bytes before a protocol
        reply on one line). Text formats without such evidence count none."""
        return 0

    def _slots(self, m: int) -> np.ndarray:
        """Counter values for the next ``m`` data lines."""
        k = self._slot + np.arange(m, dtype=np.int64)
        self._slot += m
        return k
