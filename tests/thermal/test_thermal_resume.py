"""A thermal session resumed after a station restart (DESIGN section 6) fits the whole ramp:
the still runs, temperatures and bins recorded before the restart count, as a
multi-position session's poses do. The vehicle (ArduPilot, no ``msg=`` in the device
string: a thermal plan picks the messages with the IMU temperature itself) runs on while
the station is away, its clock going on: the gap is closed for the fit."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from drivers.simulated.device import OperatorConfig
from drivers.simulated.mavlink_vehicle import MavlinkVehicle
from drivers.simulated.thermal import polynomial_about
from station.recordings.imurec import read_imurec
from station.sessions import CreateSession, SessionManager
from station.settings import Settings
from station.storage import Store
from tests.thermal.session_support import SMALL_CHAMBER, write_plans

RAMP = {
    "thermal": "ramp", "thermal_from": "20", "thermal_to": "34", "thermal_rate": "2",
    "thermal_soak": "20",
}  # fmt: skip
#: the chamber soaks at 20 °C until the test starts the ramp (a loaded machine may be slow
#: to start the session: the ramp must not begin without it)
SOAK = {**RAMP, "thermal_soak": "1e6"}
STILL = OperatorConfig(warmup_s=1e6)  # the vehicle rests on the chamber's floor throughout


@pytest.fixture
def setup(tmp_path: Path) -> Iterator[tuple[Settings, Store, Path]]:
    settings = Settings(data_dir=tmp_path / "data", station_id="thermal-resume")
    store = Store(settings.resolved_database_url)
    yield settings, store, write_plans(tmp_path / "plans")
    store.close()


def _wait(s, until, timeout: float, what: str) -> dict:
    deadline = time.monotonic() + timeout
    snap = s.snapshot()
    while time.monotonic() < deadline:
        snap = s.snapshot()
        if until(snap):
            return snap
        assert snap["state"] not in ("failed", "cancelled"), snap["error"]
        time.sleep(0.05)
    raise AssertionError(f"{what}: {snap['state']} {snap['progress'].get('thermal')}")


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_resumed_thermal_session_fits_the_ramp_before_and_after_the_restart(setup) -> None:
    settings, store, plans = setup
    v = MavlinkVehicle(
        flavour="ardupilot", imus=1, rate_hz=25.0, speed=20.0, seed=14, fresh=True,
        operator=STILL, thermal=SOAK,
    ).start()  # fmt: skip
    first = SessionManager(settings, store, {}, plans_dir=plans)
    second = SessionManager(settings, store, {}, plans_dir=plans)
    try:
        device = v.device_string(profile="ardupilot")
        s1 = first.create(CreateSession(device=device, plan="small-chamber"))
        _wait(s1, lambda sn: sn["state"] == "collecting", 60, "collecting")
        v.set_temperature(34.0, 2.0)  # the ramp starts
        # 7 of the plan's 10 °C before the station goes: the rest alone is not enough
        snap = _wait(
            s1,
            lambda sn: (sn["progress"].get("thermal") or {}).get("covered_c", 0) >= 7.0,
            120,
            "the first part of the ramp",
        )
        # the chamber holds while the station is away (a loaded machine may take seconds
        # to reconnect: the bins of the temperatures meanwhile would stay short)
        v.set_temperature(float(snap["progress"]["thermal"]["temp_c"]), 2.0)
        first.cancel(s1.id)  # the station stops; the recording is kept as it was
        assert s1.wait_for({"cancelled"}, 20)
        path = s1.cfg.recording_path
        before = read_imurec(path).rows
        t_stop = float(before[-1, 0])
        temp_first, temp_stop = float(before[:25, 7].mean()), float(before[-25:, 7].mean())
        assert temp_stop > temp_first + 6.5

        s2 = second.resume(s1.id)
        assert s2 is not None and s2.id == s1.id
        _wait(s2, lambda sn: sn["state"] == "collecting", 60, "resumed")
        # the progress goes on from the recording (computed at once or within 0.5 s)
        _wait(
            s2,
            lambda sn: (sn["progress"].get("thermal") or {}).get("covered_c", 0) >= 6.5,
            30,
            "the recorded span counts",
        )
        v.set_temperature(34.0, 2.0)  # the chamber ramps on
        snap = _wait(s2, lambda sn: sn["state"] == "review", 150, "the ramp after the restart")
        th = snap["progress"]["thermal"]
        assert th["covered_c"] >= 10.0 and th["ready"], th
        assert snap["warmup"]["resumed"] is True
        # the still runs the fit uses: before and after the restart
        runs = np.asarray(s2.streams[0].thermal_runs)
        assert (runs[:, 0] < t_stop).any() and (runs[:, 1] > t_stop).any(), (runs, t_stop)
        result = s2.result()
        temps = result["thermal"]["temperature"]
        # the coldest still blocks are from before the restart
        assert temps["min"] < temp_first + 1.0 and temps["span"] >= 10.0, (temps, temp_first)
        # the vehicle's clock went on meanwhile: one gap, closed for the fit
        assert len(result["recording"]["breaks"]) == 1, result["recording"]
        spans = [c for c in snap["review"]["checks"] if c["name"].endswith("thermal_span_c")]
        assert spans and all(c["pass"] for c in spans)
        part = result["thermal"]["gyroscope"]
        truth = polynomial_about(v.thermals[0].truth.gyro_coef, part["reference_c"])
        coef, std = np.asarray(part["coefficients"]), np.asarray(part["std"])
        assert np.all(np.abs(coef[:, 1] - truth[:, 1]) < 5 * std[:, 1] + 2e-6)
        rows = read_imurec(path).rows
        assert rows.shape[0] > 0 and np.all(np.diff(rows[:, 0]) > 0)
        assert float(rows[0, 0]) < t_stop < float(rows[-1, 0])  # one file across the restart
    finally:
        first.close(timeout=10)
        second.close(timeout=10)
        v.stop()


def test_still_runs_after_a_closed_gap_move_back_with_the_samples() -> None:
    """The fit closes a reconnect / resume gap by moving the later samples back
    (load_stream_recording); the still runs, in streamed device time, move with them."""
    from types import SimpleNamespace

    from station.sessions.phases.thermal_fit import _intervals

    rate = 10.0
    streamed = np.concatenate([np.arange(0, 100, 0.1), np.arange(160, 260, 0.1)])
    t = streamed.copy()
    t[1000:] -= 60.0 - 0.1  # closed: one step after the last sample before the gap
    stream = SimpleNamespace(thermal_runs=[[10.0, 90.0], [170.0, 250.0]], window=5, rate=rate)
    closed = [{"t": 99.9, "gap_s": 60.1}]
    a, b = _intervals(t, stream, closed)
    trim = 5 / rate
    # each interval holds the samples of its run (streamed times), trimmed by the window
    for (t0, t1), i, j in zip(stream.thermal_runs, a, b, strict=True):
        got = streamed[i:j]
        assert got[0] == pytest.approx(t0 + trim, abs=0.11)
        assert got[-1] == pytest.approx(t1 - trim, abs=0.11)
    a0, _ = _intervals(t, stream)  # without the gap: the second run would start 60 s late
    assert streamed[a0[-1]] > 170.0 + 50.0


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_kill_9_and_restart_of_the_station_process_resumes_the_thermal_session(
    tmp_path: Path,
) -> None:
    """The same through ``station serve``: a hard kill (no shutdown code runs), a restart,
    the session resumed from its recording and fitted over the whole ramp."""
    import shutil
    import signal

    import httpx

    from tests.service.test_e2e_service import REPO, _wait_state, serve

    configs = tmp_path / "configs"
    shutil.copytree(REPO / "configs", configs)
    write_plans(configs / "plans")
    # the small chamber ramp with room in its time limit: a loaded machine is slow to restart
    (configs / "plans" / "small-chamber-long.toml").write_text(
        SMALL_CHAMBER.format(
            name="small-chamber-long", poses=1, targets="", pose_temps="[]", max_min=240.0, ramp=2.0
        ),
        encoding="utf-8",
    )
    env = {"STATION_CONFIGS_DIR": str(configs)}
    data = tmp_path / "data"
    v = MavlinkVehicle(
        flavour="ardupilot", imus=1, rate_hz=25.0, speed=20.0, seed=15, fresh=True,
        operator=STILL, thermal=SOAK,
    ).start()  # fmt: skip
    try:
        first = serve(data, env=env)
        try:
            device = v.device_string(profile="ardupilot")
            with httpx.Client(base_url=first.base, timeout=10) as http:
                r = http.post(
                    "/api/sessions", json={"device": device, "plan": "small-chamber-long"}
                )
                assert r.status_code == 201, r.text
                sid = r.json()["id"]
                snap = _wait_state(http, sid, {"collecting"}, 60)
                v.set_temperature(34.0, 2.0)  # the ramp starts
                deadline = time.monotonic() + 240
                while (snap["progress"].get("thermal") or {}).get("covered_c", 0) < 7.0:
                    assert time.monotonic() < deadline, snap["progress"].get("thermal")
                    time.sleep(0.2)
                    snap = http.get(f"/api/sessions/{sid}").json()
                v.set_temperature(float(snap["progress"]["thermal"]["temp_c"]), 2.0)  # hold
                path = Path(snap["recording"]["path"])
                time.sleep(1.0)  # the recording reaches the disk every 0.5 s wall
        finally:
            first.stop(signal.SIGKILL)  # a hard kill: no shutdown code runs
        before = read_imurec(path).rows
        temp_first = float(before[:25, 7].mean())
        assert float(before[-25:, 7].mean()) > temp_first + 6.5
        second = serve(data, env=env)
        try:
            with httpx.Client(base_url=second.base, timeout=10) as http:
                snap = _wait_state(http, sid, {"collecting"}, 60)
                assert snap["warmup"]["resumed"] is True
                v.set_temperature(34.0, 2.0)  # the chamber ramps on
                snap = _wait_state(http, sid, {"review"}, 300)
                th = snap["progress"]["thermal"]
                assert th["covered_c"] >= 10.0 and th["ready"], th
                result = http.get(f"/api/sessions/{sid}/result").json()
        finally:
            second.stop()
        temps = result["thermal"]["temperature"]
        assert temps["min"] < temp_first + 1.0 and temps["span"] >= 10.0, temps
        spans = [c for c in snap["review"]["checks"] if c["name"].endswith("thermal_span_c")]
        assert spans and all(c["pass"] for c in spans)
        assert "interrupted by the last shutdown" in second.log.read_text()
    finally:
        v.stop()
