"""The per-session event bus: thread-safe publish, asyncio subscribers, bounded queues."""

from __future__ import annotations

import asyncio
import threading

from station.sessions.events import EventBus


def test_subscriber_gets_snapshot_then_events_from_another_thread():
    bus = EventBus("s-1", lambda: {"state": "warmup"})

    async def main() -> list[dict]:
        got: list[dict] = []

        async def consume() -> None:
            async for ev in bus.subscribe():
                got.append(ev)

        task = asyncio.create_task(consume())
        while bus.subscriber_count() == 0:
            await asyncio.sleep(0.001)

        def producer() -> None:
            for i in range(50):
                bus.publish("progress", {"i": i}, t_device=i * 0.5)
            bus.close()

        threading.Thread(target=producer).start()
        await asyncio.wait_for(task, 5)
        return got

    got = asyncio.run(main())
    assert got[0]["type"] == "snapshot" and got[0]["state"] == "warmup"
    body = got[1:]
    assert [e["i"] for e in body] == list(range(50))
    assert [e["seq"] for e in body] == list(range(1, 51))
    assert all(e["session"] == "s-1" and e["time"].endswith("Z") for e in body)
    assert body[3]["t_device"] == 1.5
    assert bus.subscriber_count() == 0


def test_slow_subscriber_drops_oldest_and_counts():
    bus = EventBus("s-2", lambda: {}, maxsize=10)

    async def main() -> tuple[list[int], int]:
        it = bus.subscribe(snapshot=False).__aiter__()
        first = asyncio.ensure_future(it.__anext__())
        await asyncio.sleep(0.01)  # the subscription is registered and waiting
        for i in range(100):
            bus.publish("live", {"i": i})
        await asyncio.sleep(0.05)  # let the loop run the deliveries
        seen = [(await first)["i"]]
        bus.close()
        async for ev in it:
            seen.append(ev["i"])
        return seen, bus.dropped

    seen, dropped = asyncio.run(main())
    assert seen[-1] == 99  # the newest survive
    assert len(seen) <= 11
    assert dropped == 100 - len(seen)
    assert seen == sorted(seen)


def test_history_and_closed_bus():
    bus = EventBus("s-3", lambda: {"state": "done"})
    bus.publish("state", {"from": "a", "to": "b"})
    bus.publish("prompt", {"text": "x", "target": None})
    bus.close()
    assert [e["type"] for e in bus.history()] == ["state", "prompt"]
    assert len(bus.history("prompt")) == 1

    async def late() -> list[dict]:
        return [ev async for ev in bus.subscribe()]

    # a client arriving after the end gets the final snapshot and the stream ends
    events = asyncio.run(late())
    assert [e["type"] for e in events] == ["snapshot"]
