"""Events to the line: webhooks (signed, on-disk queue, back-off) and MQTT (Mosquitto)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from station.notify import Notifier, sign, verify_signature
from station.notify.senders import NotifyConfigError, topic_part
from station.notify.testing import (
    MosquittoBroker,
    MqttCollector,
    WebhookReceiver,
    first_copies,
    in_order_per_session,
    port_open,
)

TOKEN = "line-token-123"


@pytest.fixture
def receiver() -> Iterator[WebhookReceiver]:
    r = WebhookReceiver(token=TOKEN)
    r.start()
    yield r
    r.stop()


def _notifier(tmp_path: Path, **kw) -> Notifier:
    return Notifier(
        "line-3", tmp_path / "data", token=TOKEN, backoff_initial_s=0.05, backoff_max_s=0.5, **kw
    )


def _wait(pred, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > end:
            return False
        time.sleep(0.02)
    return True


def test_signature_is_hmac_sha256_of_the_body() -> None:
    body = b'{"kind":"state"}'
    assert sign(body, "k1").startswith("sha256=") and len(sign(body, "k1")) == 71
    assert verify_signature(body, "k1", sign(body, "k1"))
    assert not verify_signature(body + b" ", "k1", sign(body, "k1"))
    assert not verify_signature(body, "k2", sign(body, "k1"))
    assert not verify_signature(body, "k1", None)


def test_webhook_delivers_signed_events_in_order(tmp_path: Path, receiver: WebhookReceiver) -> None:
    n = _notifier(tmp_path, webhook_url=receiver.url)
    for i in range(10):
        n.publish("state", {"session": f"s-{i % 2}", "to": f"state-{i}"})
    n.publish("calibration", {"calibration_id": 4, "outcome": "verified"})
    assert n.wait_empty(10)
    n.close()
    got = receiver.received
    assert len(got) == 11 and receiver.bad_signatures == 0
    assert in_order_per_session(got)
    assert [e["payload"]["to"] for e in got[:10]] == [f"state-{i}" for i in range(10)]
    assert got[0]["station"] == "line-3" and got[0]["session"] == "s-0" and got[0]["seq"] == 1
    assert got[-1]["session"] is None and got[-1]["payload"]["outcome"] == "verified"
    assert receiver.headers[0]["X-Station-Event"] == "state"
    assert receiver.headers[0]["X-Station-Delivery"] == got[0]["id"]
    assert not list((tmp_path / "data" / "outbox" / "webhook").glob("*.json")), "queue emptied"


def test_webhook_down_for_seconds_loses_nothing(tmp_path: Path, receiver: WebhookReceiver) -> None:
    n = _notifier(tmp_path, webhook_url=receiver.url)
    sessions = ["s-a", "s-b", "s-c"]
    for i in range(9):
        n.publish("progress", {"session": sessions[i % 3], "i": i})
    assert _wait(lambda: len(receiver.received) == 9, 10)
    receiver.stop()
    t0 = time.monotonic()
    worst = 0.0
    i = 9
    while time.monotonic() - t0 < 3.0:  # produced while the receiver is down
        start = time.perf_counter()
        n.publish("progress", {"session": sessions[i % 3], "i": i})
        worst = max(worst, time.perf_counter() - start)
        i += 1
        time.sleep(0.01)
    assert n.stats()["webhook"]["pending"] > 0 and n.stats()["webhook"]["failed_attempts"] > 0
    receiver.start()
    for _ in range(6):
        n.publish("progress", {"session": sessions[i % 3], "i": i})
        i += 1
    assert n.wait_empty(15), n.stats()
    n.close()
    got = first_copies(receiver.received)
    assert len(got) == i, "every event produced was delivered"
    assert in_order_per_session(got)
    assert [e["payload"]["i"] for e in got] == list(range(i)), "one queue: global order too"
    assert worst < 0.2, f"publish blocked {worst:.3f} s while the receiver was down"


def test_refused_event_is_set_aside_and_queue_goes_on(tmp_path: Path) -> None:
    bad = WebhookReceiver(status=400)
    bad.start()
    n = _notifier(tmp_path, webhook_url=bad.url)
    n.publish("state", {"session": "s-1"})
    n.publish("state", {"session": "s-1"})
    assert n.wait_empty(5)
    assert n.stats()["webhook"]["dead"] == 2
    assert len(list((tmp_path / "data" / "outbox" / "webhook" / "dead").glob("*.json"))) == 2
    n.close()
    bad.stop()


def test_queued_events_survive_a_restart(tmp_path: Path) -> None:
    down = WebhookReceiver(token=TOKEN)  # not started: connection refused
    n = _notifier(tmp_path, webhook_url=down.url)
    for i in range(5):
        n.publish("state", {"session": "s-r", "i": i})
    time.sleep(0.2)
    n.close()
    assert len(list((tmp_path / "data" / "outbox" / "webhook").glob("*.json"))) == 5
    down.start()
    again = _notifier(tmp_path, webhook_url=down.url)
    again.publish("state", {"session": "s-r2", "i": 5})
    assert again.wait_empty(10)
    again.close()
    down.stop()
    assert [e["payload"]["i"] for e in down.received] == [0, 1, 2, 3, 4, 5]


def test_bad_urls_are_typed_errors_and_no_receiver_is_a_no_op(tmp_path: Path) -> None:
    with pytest.raises(NotifyConfigError, match="STATION_WEBHOOK_URL"):
        _notifier(tmp_path, webhook_url="ftp://x")
    with pytest.raises(NotifyConfigError, match="STATION_MQTT_URL"):
        _notifier(tmp_path, mqtt_url="http://broker")
    quiet = _notifier(tmp_path)
    assert not quiet.enabled and quiet.publish("state", {"session": "s"}) is None
    assert topic_part("a/b+#c d") == "a_b_c_d"


def test_from_settings_reads_the_environment(
    tmp_path: Path, receiver: WebhookReceiver, settings
) -> None:
    n = Notifier.from_settings(settings, env={"STATION_WEBHOOK_URL": receiver.url})
    assert set(n.outboxes) == {"webhook"}
    assert n.outboxes["webhook"].folder == settings.data_dir / "outbox" / "webhook"
    n.close()


# ---------------------------------------------------------------- MQTT
@pytest.fixture(scope="module")
def mosquitto_1883(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """The machine's Mosquitto on 127.0.0.1:1883, started here when not running."""
    broker = None
    if not port_open("127.0.0.1", 1883):
        try:
            broker = MosquittoBroker(tmp_path_factory.mktemp("mosquitto"), port=1883)
            broker.start()
        except (FileNotFoundError, RuntimeError) as exc:
            pytest.skip(f"no MQTT broker on 127.0.0.1:1883: {exc}")
    yield "mqtt://127.0.0.1:1883"
    if broker is not None:
        broker.stop()


def test_mqtt_topics_per_station_and_session(tmp_path: Path, mosquitto_1883: str) -> None:
    station = f"line-{time.monotonic_ns() % 100000}"
    sub = MqttCollector("127.0.0.1", 1883, topic=f"station/{station}/#")
    assert sub.subscribed.wait(5)
    n = Notifier(station, tmp_path / "data", mqtt_url=mosquitto_1883, backoff_initial_s=0.05)
    n.publish("state", {"session": "s-1", "to": "collecting"})
    n.publish("state", {"session": "s-1", "to": "fitting"})
    n.publish("calibration", {"session": "s-1", "outcome": "verified"})
    n.publish("hello", {})
    assert n.wait_empty(10), n.stats()
    assert _wait(lambda: len(sub.messages) == 4, 5), sub.messages
    n.close()
    sub.close()
    topics = [t for t, _ in sub.messages]
    assert topics == [
        f"station/{station}/session/s-1/state",
        f"station/{station}/session/s-1/state",
        f"station/{station}/session/s-1/calibration",
        f"station/{station}/hello",
    ]
    assert [m["payload"].get("to") for _, m in sub.messages[:2]] == ["collecting", "fitting"]


@pytest.mark.slow
def test_mqtt_broker_down_for_seconds_loses_nothing(tmp_path: Path) -> None:
    try:
        broker = MosquittoBroker(tmp_path / "broker")
        broker.start()
    except (FileNotFoundError, RuntimeError) as exc:
        pytest.skip(str(exc))
    sub = MqttCollector("127.0.0.1", broker.port, client_id="collector-down-test")
    try:
        assert sub.subscribed.wait(5)
        n = Notifier(
            "line-9",
            tmp_path / "data",
            mqtt_url=broker.url,
            backoff_initial_s=0.05,
            backoff_max_s=0.5,
        )
        i = 0
        for _ in range(5):
            n.publish("progress", {"session": f"s-{i % 2}", "i": i})
            i += 1
        assert n.wait_empty(10)
        broker.stop()
        t0 = time.monotonic()
        while time.monotonic() - t0 < 3.0:
            n.publish("progress", {"session": f"s-{i % 2}", "i": i})
            i += 1
            time.sleep(0.02)
        broker.start()
        for _ in range(5):
            n.publish("progress", {"session": f"s-{i % 2}", "i": i})
            i += 1
        assert n.wait_empty(20), n.stats()
        assert _wait(lambda: len(first_copies([m for _, m in sub.messages])) == i, 10)
        n.close()
    finally:
        sub.close()
        broker.stop()
    got = first_copies([m for _, m in sub.messages])
    assert sorted(e["payload"]["i"] for e in got) == list(range(i))
    assert in_order_per_session(got)
