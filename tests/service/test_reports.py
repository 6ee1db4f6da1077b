"""Certificates per unit: GET /api/calibrations/{id}/report (HTML and PDF, parsed back)."""

from __future__ import annotations

import hashlib
import io
from collections.abc import Iterator
from pathlib import Path

import pypdf
import pytest
from fastapi.testclient import TestClient
from service_fakes import FakeManager, make_record

from station import __version__
from station.api import create_app
from station.reports.certificate import fmt
from station.settings import Settings
from station.storage import Store


@pytest.fixture
def stored(settings: Settings) -> Iterator[tuple[TestClient, Store, dict]]:
    store = Store(settings.resolved_database_url)
    app = create_app(settings, FakeManager(settings, store), store=store)
    rec_path = settings.recordings_dir / "s-cert.imurec"
    rec_path.parent.mkdir(parents=True, exist_ok=True)
    rec_path.write_bytes(b"\x89IMUREC\n" + bytes(range(256)) * 40)
    dev = store.upsert_device("SIM-CERT-1", "sim", "DUT-42", "station-fw 2.3.1", "bench sim")
    store.create_session(
        "s-cert", dev, "ann", "line-3", "sim:?seed=4", "default", rec_path, serial="DUT-42"
    )
    record = make_record(4)
    record["recording"] = {"path": str(rec_path)}
    record["poses"] = [
        {"accel_residual_rms_before": 0.2 + 0.01 * i, "accel_residual_rms_after": 0.01}
        for i in range(12)
    ]
    record["motions"] = [{"gyro_residual_rad": 0.001 * (i + 1)} for i in range(11)]
    good = store.save_calibration("s-cert", "DUT-42", {**record, "product": "sim-imu"})
    store.set_outcome(good, "verified")
    bad = make_record(5)
    bad["accelerometer"]["scale"][1] = 1.3  # outside sim-imu's [0.9, 1.1]
    other = store.save_calibration("s-cert", "DUT-42", {**bad, "product": "sim-imu"})
    info = {
        "good": good,
        "other": other,
        "record": record,
        "sha": hashlib.sha256(rec_path.read_bytes()).hexdigest(),
    }
    with TestClient(app, base_url="http://127.0.0.1") as client:
        yield client, store, info
    store.close()


def _pdf_text(content: bytes) -> str:
    reader = pypdf.PdfReader(io.BytesIO(content))
    return "\n".join(page.extract_text() for page in reader.pages)


def test_pdf_certificate_parses_back_with_every_field(stored) -> None:
    client, _, info = stored
    r = client.get(f"/api/calibrations/{info['good']}/report", params={"format": "pdf"})
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/pdf"
    assert r.headers["x-calibration-outcome"] == "verified"
    assert r.content.startswith(b"%PDF-")
    text = _pdf_text(r.content)
    flat = " ".join(text.split())
    for expected in (
        "DUT-42",
        "sim-imu",
        "line-3",
        "ann",
        "station-fw 2.3.1",
        __version__,
        info["sha"],
        "Outcome: verified",
        "Spec verdict: PASS",
    ):
        assert expected in flat, f"{expected!r} not in the PDF text"
    rec = info["record"]
    for value in (rec["accelerometer"]["scale"][0], rec["gyroscope"]["bias"][2]):
        assert fmt(value, 8) in flat
    # the product's checks with both limits
    assert "accelerometer scale s_x" in flat and "0.9" in flat and "1.1" in flat
    assert "Residuals" in flat, "the plots are drawn in the PDF"
    assert len(pypdf.PdfReader(io.BytesIO(r.content)).pages) >= 1


def test_pdf_of_an_unverified_failing_unit_says_so(stored) -> None:
    client, _, info = stored
    r = client.get(f"/api/calibrations/{info['other']}/report?format=pdf")
    flat = " ".join(_pdf_text(r.content).split())
    assert "Outcome: not_written" in flat and "NOT on the device" in flat
    assert "Spec verdict: FAIL" in flat
    assert "accelerometer scale s_y 1.3 0.9 1.1 FAIL" in flat  # its check row, both limits


def test_html_certificate_is_printable_with_svg_plots(stored) -> None:
    client, _, info = stored
    r = client.get(f"/api/calibrations/{info['good']}/report")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    page = r.text
    assert "<script" not in page and page.count("<svg") == 2
    assert "DUT-42" in page and info["sha"] in page and "data-outcome='verified'" in page
    assert "@media print" in page
    assert "data-key='accelerometer.scale.s_x'" in page


def test_report_errors(stored) -> None:
    client, _, _ = stored
    r = client.get("/api/calibrations/9999/report")
    assert r.status_code == 404 and r.json()["error"]["code"] == "calibration_not_found"
    assert client.get("/api/calibrations/1/report?format=docx").status_code == 422


def test_no_recording_file_is_stated(stored, tmp_path: Path) -> None:
    client, store, _ = stored
    cid = store.save_calibration(
        None, "DUT-X", {**make_record(1), "recording": {"path": str(tmp_path / "gone")}}
    )
    flat = " ".join(
        _pdf_text(client.get(f"/api/calibrations/{cid}/report?format=pdf").content).split()
    )
    assert "no recording file" in flat and "Checks of the review" in flat


def test_a_held_parameter_reads_held_not_plus_minus_zero() -> None:
    from station.reports.certificate import _parameters
    from station.reports.render import _sigma_text

    rec = make_record(5)
    rec["gyroscope"]["std"]["scale"] = [None, None, None]
    rec["gyroscope"]["held"] = {
        "scale": {
            n: {
                "value": 1.0,
                "why": "the motions do not turn the device enough",
                "by": "observability",
            }
            for n in ("s_x", "s_y", "s_z")
        }
    }
    rows = {p["key"]: p for p in _parameters(rec)}
    held = rows["gyroscope.scale.s_y"]
    assert held["std"] is None and held["held"] == "the motions do not turn the device enough"
    assert _sigma_text(held) == "held (not measured)"
    fitted = rows["accelerometer.scale.s_y"]
    assert fitted["held"] is None and _sigma_text(fitted).startswith("± ")
