"""The parameter client's retries on a slow link: the late end of an earlier try's list
must not complete the retry with the lines it did not collect."""

from __future__ import annotations

from drivers.serial import station_protocol as sp
from drivers.serial.param_client import ParamClient, answers_kind

VALUES = {"A": 1.0, "B": 2.5, "C": -3.0}


def pval(name: str) -> sp.Message:
    msg = sp.decode(sp.encode("PVAL", name, sp.format_value(VALUES[name])).rstrip(b"\r\n"))
    assert msg is not None
    return msg


def pack(n: int) -> sp.Message:
    msg = sp.decode(sp.encode("PACK", "LIST", str(n)).rstrip(b"\r\n"))
    assert msg is not None
    return msg


def test_late_list_end_of_a_timed_out_try_does_not_complete_the_retry() -> None:
    tries: list[int] = []
    client: ParamClient

    def write(_: bytes) -> None:
        tries.append(1)
        if len(tries) == 1:  # a loaded host: the first list comes too late, half of it now
            client.feed(pval("A"))
            client.feed(pval("B"))
        else:  # its end arrives after the retry went out, then the retry's own list
            client.feed(pval("C"))
            client.feed(pack(3))
            for name in VALUES:
                client.feed(pval(name))
            client.feed(pack(3))

    client = ParamClient(write, timeout=0.05, tries=3)
    msg, lines = client.request(("PLIST",), answers_kind("PACK", "LIST"), collect=True)
    assert msg.kind == "PACK" and len(tries) == 2
    assert [m.field(0) for m in lines] == ["A", "B", "C"]


def test_lists_short_on_every_try_are_returned_for_the_caller_to_report() -> None:
    client: ParamClient

    def write(_: bytes) -> None:  # a link that drops lines: every list comes short
        client.feed(pval("A"))
        client.feed(pack(3))

    client = ParamClient(write, timeout=0.05, tries=3)
    msg, lines = client.request(("PLIST",), answers_kind("PACK", "LIST"), collect=True)
    assert msg.field(1) == "3" and [m.field(0) for m in lines] == ["A"]
