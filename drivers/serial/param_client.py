"""Request/reply over the station's parameter protocol, interleaved with the data stream.

The caller's thread sends a request and waits; the driver's port-reader
thread hands every protocol line it meets in the stream to :meth:`feed`,
which wakes the caller whose request it answers. One request is in flight at
a time; a request without an answer is sent again (3 tries in all) before
:class:`DeviceTimeout`. A reply that arrives late updates the known values
but completes nothing, so a timed-out request leaves no hidden state.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field

from drivers.errors import DeviceTimeout, DriverError
from drivers.serial import station_protocol as sp

Matcher = Callable[[sp.Message], bool]


@dataclass
class _Pending:
    match: Matcher
    collect: bool = False  # PLIST: gather PVAL lines until the final message
    lines: list[sp.Message] = field(default_factory=list)
    answer: sp.Message | None = None
    done: threading.Event = field(default_factory=threading.Event)
    #: a list end whose count the lines collected do not reach, with those lines
    short: tuple[sp.Message, list[sp.Message]] | None = None


def answers_name(name: str) -> Matcher:
    """A PVAL or a PERR (other than a checksum complaint) about ``name``."""

    def match(m: sp.Message) -> bool:
        if m.kind == "PVAL":
            return m.field(0) == name
        return m.kind == "PERR" and m.field(0) != "BADCS" and m.field(1) == name

    return match


def answers_kind(kind: str, first: str | None = None) -> Matcher:
    """A message of ``kind`` (with first field ``first``) or a PERR about no parameter."""

    def match(m: sp.Message) -> bool:
        if m.kind == kind and (first is None or m.field(0) == first):
            return True
        return m.kind == "PERR" and m.field(0) not in ("BADCS",) and m.field(1) == ""

    return match


class ParamClient:
    def __init__(
        self,
        write: Callable[[bytes], None],
        timeout: float = 0.5,
        tries: int = 3,
        on_value: Callable[[str, float], None] | None = None,
        pump: Callable[[_Pending, float], bool] | None = None,
    ) -> None:
        self._write = write
        #: reads replies on the caller's own thread until the request is answered or
        #: ``timeout`` s pass (one thread hand-over less than a reader thread + feed)
        self.pump = pump
        self.timeout = timeout
        self.tries = tries
        self.on_value = on_value
        self._busy = threading.Lock()
        self._pending: _Pending | None = None
        self._guard = threading.Lock()
        self._error: DriverError | None = None
        self.values: dict[str, float] = {}
        self.unsolicited = 0

    # ------------------------------------------------------------ caller side
    def request(
        self,
        fields: tuple[str, ...],
        match: Matcher,
        *,
        collect: bool = False,
        tries: int | None = None,
    ) -> tuple[sp.Message, list[sp.Message]]:
        """Send ``fields`` as one line and wait for the matching answer.

        Returns the answer and (``collect``) the PVAL lines before it. Raises
        DeviceTimeout after ``tries`` sends, or the link's error.
        """
        line = sp.encode(*fields)
        short = None
        with self._busy:
            for _ in range(tries or self.tries):
                pending = _Pending(match, collect)
                with self._guard:
                    if self._error is not None:
                        raise self._error
                    self._pending = pending
                self._write(line)
                if self.pump is not None:
                    answered = self.pump(pending, self.timeout)
                else:
                    answered = pending.done.wait(self.timeout)
                with self._guard:
                    self._pending = None
                    if self._error is not None and pending.answer is None:
                        raise self._error
                if answered and pending.answer is not None:
                    return pending.answer, pending.lines
                short = pending.short or short
            if short is not None:  # lists came, each short: the caller says what is missing
                return short
            raise DeviceTimeout(
                f"no answer to {fields[0]} {' '.join(fields[1:2])} after {tries or self.tries} tries",
                hint="check that the device runs the station firmware and the port settings",
            )

    def send(self, fields: tuple[str, ...]) -> None:
        """Fire and forget (e.g. a pose hint to a simulated device)."""
        self._write(sp.encode(*fields))

    # --------------------------------------------------------- reader side
    def feed(self, msg: sp.Message) -> None:
        """One decoded protocol line from the stream (reader thread)."""
        if msg.kind == "PVAL":
            try:
                value = sp.parse_value(msg.field(1))
            except ValueError:
                value = None
            if value is not None:
                self.values[msg.field(0)] = value
                if self.on_value is not None:
                    self.on_value(msg.field(0), value)
        with self._guard:
            p = self._pending
            if p is None or p.done.is_set():
                self.unsolicited += 1
                return
            if p.match(msg):
                if p.collect and _short(msg, p.lines):
                    # the end of an earlier try's list (it came late, its lines went to
                    # that try): this try's own list follows, lines and all
                    p.short = (msg, list(p.lines))
                    p.lines.clear()
                    return
                p.answer = msg
                p.done.set()
            elif p.collect and msg.kind == "PVAL":
                p.lines.append(msg)

    def fail(self, error: DriverError) -> None:
        """The link is gone: wake the waiting caller with ``error``."""
        with self._guard:
            self._error = error
            if self._pending is not None:
                self._pending.done.set()

    def reset(self) -> None:
        with self._guard:
            self._error = None
            self._pending = None


def _short(msg: sp.Message, lines: list[sp.Message]) -> bool:
    """A list's final message (``PACK LIST N``) with fewer than N lines collected."""
    count = msg.field(1) if msg.kind == "PACK" else ""
    return count.isdigit() and int(count) > len(lines)
