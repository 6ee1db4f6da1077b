"""Run the ``dronecan`` package's node machinery over a python-can 4.6 bus.

``dronecan`` 1.0.27's own python-can driver does not work with python-can 4.6:

1. its writer thread calls ``bus.flush_tx_buffer()`` after every frame, which
   python-can 4.x's ``BusABC`` (and so the virtual interface) leaves as
   ``NotImplementedError``; the error lands in a feedback queue and breaks the
   next send or receive;
2. its ``receive(timeout)`` passes ``timeout * 1000`` (milliseconds) to
   ``bus.recv()``, which takes seconds, so ``Node.spin(1.0)`` can block for
   1 000 s; it also swallows receive errors.

:class:`PythonCanAdapter` is a ``dronecan`` driver around an already open
bus-like object (anything with python-can's ``send(msg)`` and
``recv(timeout_s)``): frames are sent synchronously (no flush needed), timeouts
stay in seconds, and bus errors propagate as :class:`can.CanError` so the
caller can turn them into a disconnect.
"""

from __future__ import annotations

import time
from typing import Any, Protocol

import can
from dronecan.driver.common import AbstractDriver, CANFrame


class BusLike(Protocol):
    def send(self, msg: can.Message, timeout: float | None = None) -> None: ...

    def recv(self, timeout: float | None = None) -> can.Message | None: ...


class PythonCanAdapter(AbstractDriver):
    """A ``dronecan`` CAN driver over a python-can bus (or a bus-like router).

    ``close()`` does not shut the bus down: whoever opened it owns it.
    """

    def __init__(self, bus: BusLike) -> None:
        super().__init__()
        self.bus = bus

    def receive(self, timeout: float | None = None) -> CANFrame | None:
        """Next extended frame or None; ``timeout`` in seconds (None: block)."""
        deadline = None if timeout is None else time.monotonic() + max(timeout, 0.0)
        while True:
            remaining = None if deadline is None else max(deadline - time.monotonic(), 0.0)
            msg = self.bus.recv(timeout=remaining)
            if msg is None:
                return None
            if msg.is_extended_id and not msg.is_error_frame and not msg.is_remote_frame:
                frame = CANFrame(
                    msg.arbitration_id,
                    bytearray(msg.data),
                    True,
                    ts_monotonic=time.monotonic(),
                    ts_real=time.time(),
                    canfd=bool(msg.is_fd),
                )
                self._rx_hook(frame)
                return frame
            if deadline is not None and time.monotonic() >= deadline:
                return None

    def send_frame(self, frame: CANFrame) -> None:
        msg = can.Message(
            arbitration_id=frame.id,
            is_extended_id=frame.extended,
            data=bytes(frame.data),
            is_fd=bool(frame.canfd),
        )
        self.bus.send(msg)
        self._tx_hook(frame)

    def send(self, message_id: int, message: Any, extended: bool = False, canfd: bool = False):
        self.send_frame(CANFrame(message_id, message, extended, canfd=canfd))

    def close(self) -> None:
        """Nothing to release: the bus belongs to the caller."""
