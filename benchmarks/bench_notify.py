"""Line events with the receiver down in the middle: delivered / produced, order per session.

For each receiver (a webhook server, a Mosquitto broker of our own), 6 sessions
publish events at RATE/s for UP s, the receiver goes down for DOWN s (default 60)
while they keep publishing, comes back, they publish UP s more; then we wait for
the queue to drain. Figures: events produced, delivered (first copies), duplicates,
in order per session, drain time after the receiver came back, worst publish() time.

    .venv/bin/python benchmarks/bench_notify.py [--down 60] [--up 5] [--rate 50] [--only webhook|mqtt]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from station.notify import Notifier
from station.notify.testing import (
    MosquittoBroker,
    MqttCollector,
    WebhookReceiver,
    first_copies,
    in_order_per_session,
)

SESSIONS = [f"s-{k}" for k in range(6)]


def _produce(
    n: Notifier, seconds: float, rate: float, counter: list[int], worst: list[float]
) -> None:
    end = time.monotonic() + seconds
    period = 1.0 / rate
    while time.monotonic() < end:
        i = counter[0]
        t = time.perf_counter()
        n.publish("progress", {"session": SESSIONS[i % len(SESSIONS)], "i": i})
        worst[0] = max(worst[0], time.perf_counter() - t)
        counter[0] += 1
        time.sleep(period)


def run(kind: str, down: float, up: float, rate: float, folder: Path) -> dict:
    counter, worst = [0], [0.0]
    if kind == "webhook":
        receiver = WebhookReceiver(token="bench-token-123")
        receiver.start()
        n = Notifier("bench", folder / "data", webhook_url=receiver.url, token="bench-token-123")
        stop, start = receiver.stop, receiver.start

        def received() -> list[dict]:
            return list(receiver.received)
    else:
        broker = MosquittoBroker(folder / "broker")
        broker.start()
        sub = MqttCollector("127.0.0.1", broker.port, client_id="bench-collector")
        sub.subscribed.wait(5)
        n = Notifier("bench", folder / "data", mqtt_url=broker.url)
        stop, start = broker.stop, broker.start

        def received() -> list[dict]:
            return [m for _, m in list(sub.messages)]

    _produce(n, up, rate, counter, worst)
    time.sleep(1.0)  # what was produced so far reaches the subscriber before the outage
    stop()
    _produce(n, down, rate, counter, worst)
    start()
    back = time.monotonic()
    _produce(n, up, rate, counter, worst)
    drained = n.wait_empty(120)
    drain_s = time.monotonic() - back
    deadline = time.monotonic() + 20
    while len(first_copies(received())) < counter[0] and time.monotonic() < deadline:
        time.sleep(0.05)
    got = received()
    firsts = first_copies(got)
    stats = n.stats()[kind]
    n.close()
    if kind == "webhook":
        receiver.stop()
        bad_sig = receiver.bad_signatures
    else:
        sub.close()
        broker.stop()
        bad_sig = 0
    return {
        "receiver": kind,
        "down_s": down,
        "produced": counter[0],
        "delivered": len(firsts),
        "duplicates": len(got) - len(firsts),
        "in_order_per_session": in_order_per_session(firsts),
        "queue_drained": drained,
        "drain_after_back_s": round(drain_s, 2),
        "failed_attempts": stats["failed_attempts"],
        "worst_publish_ms": round(worst[0] * 1e3, 3),
        "bad_signatures": bad_sig,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--down", type=float, default=60.0)
    ap.add_argument("--up", type=float, default=5.0)
    ap.add_argument("--rate", type=float, default=50.0, help="events per second, all sessions")
    ap.add_argument("--only", choices=["webhook", "mqtt"])
    args = ap.parse_args()
    results = []
    for kind in [args.only] if args.only else ["webhook", "mqtt"]:
        with tempfile.TemporaryDirectory() as tmp:
            r = run(kind, args.down, args.up, args.rate, Path(tmp))
        results.append(r)
        print(
            f"{kind:8s} down {r['down_s']:.0f} s: delivered {r['delivered']}/{r['produced']}"
            f" (dups {r['duplicates']}), in order per session: {r['in_order_per_session']},"
            f" drained {r['drain_after_back_s']} s after the receiver came back,"
            f" worst publish {r['worst_publish_ms']} ms"
        )
    print(json.dumps({"bench": "notify", "results": results}))


if __name__ == "__main__":
    main()
