"""The human-like operator model (drivers/simulated/operator.py) and ``sim:?operator=human``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from session_helpers import run_to_review

from drivers.device_string import BadDeviceString, parse_device_string
from drivers.sim import SimDriver
from drivers.simulated.device import OperatorConfig, SimulatedDevice
from drivers.simulated.operator import HumanConfig, HumanOperator
from station.sessions import CreateSession
from station.sessions.plans import box_poses

pytestmark = pytest.mark.timeout(120)
RATE = 200.0


def _device(config: HumanConfig, seed: int = 1) -> tuple[SimulatedDevice, HumanOperator]:
    dev = SimulatedDevice(
        seed=seed, rate_hz=RATE, operator=OperatorConfig(warmup_s=0.0, scripted=False)
    )
    op = HumanOperator(config, seed)
    op.attach(dev)
    return dev, op


def _run(dev: SimulatedDevice, op: HumanOperator, seconds: float) -> dict[str, np.ndarray]:
    """Unpaced: tick then take 10 ms of samples at a time (what the sim driver does)."""
    out = []
    for _ in range(int(seconds * 100)):
        op.tick(dev)
        with dev._lock:
            # the operator's clock is the samples so far when unpaced
            dev._wall0 = float("inf")
        out.append(dev.samples(int(RATE / 100)))
    return {k: np.concatenate([o[k] for o in out]) for k in out[0]}


def test_reacts_turns_at_most_90_deg_s_and_holds():
    dev, op = _device(HumanConfig(tremor_deg=0.0, reaction_jitter_s=0.0))
    np.testing.assert_allclose(dev.gravity_dir(), [0, 0, -1], atol=1e-12)  # starts level
    _run(dev, op, 0.5)
    target = np.array([0.0, 1.0, 0.0])  # left side down: a 90° turn
    op.prompt(dev, target)
    op.prompt(dev, target)  # the same prompt again changes nothing
    assert len(op.log) == 1
    entry = op.log[0]
    assert entry["t_turn_start"] - entry["t_prompt"] == pytest.approx(1.0, abs=0.02)
    assert entry["turn_deg"] == pytest.approx(90.0)
    assert entry["t_turn_end"] - entry["t_turn_start"] == pytest.approx(1.875, rel=1e-6)
    t = np.arange(0.0, 6.0, 0.001)
    rot, rate = dev.schedule.evaluate(t)
    speed = np.degrees(np.linalg.norm(rate, axis=1))
    assert speed.max() <= 90.0 + 1e-6 and speed.max() > 85.0  # at the limit, not above
    moving = t[speed > 1e-9]
    assert moving.min() >= entry["t_turn_start"] - 1e-9
    assert moving.max() <= entry["t_turn_end"] + 1e-9
    # then it holds the target (until the next prompt)
    g_end = rot[-1].inv().apply([0.0, 0.0, 1.0])
    np.testing.assert_allclose(g_end, target, atol=1e-9)


def test_misses_by_at_most_miss_deg_and_sways_a_little():
    dev, op = _device(HumanConfig(miss_deg=4.0, tremor_deg=0.02), seed=4)
    s = _run(dev, op, 1.0)
    assert np.abs(s["t"][1:] - s["t"][:-1] - 1 / RATE).max() < 1e-9
    for k, target in enumerate(([1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0])):
        op.prompt(dev, np.array(target))
        _run(dev, op, 4.5)
        assert 0.0 < op.log[k]["miss_deg"] <= 4.0
    # sway while holding: small rates only (well below the detector's motion level)
    t = np.arange(op.log[-1]["t_turn_end"] + 0.1, dev.schedule.t_end - 0.1, 0.002)
    _, rate = dev.schedule.evaluate(t)
    assert 0.0 < np.degrees(np.linalg.norm(rate, axis=1)).max() < 0.2


def test_bad_operator_options_are_refused():
    for text in (
        "sim:?operator=robot",
        "sim:?operator=human&react=fast",
        "sim:?operator=human&miss=-1",
    ):
        with pytest.raises(BadDeviceString):  # at parse (drivers/options.py) or at open
            SimDriver(parse_device_string(text)).open()


def test_session_with_a_human_on_named_box_poses(make_manager):
    """A whole session on box18 by the human model: named poses, all reached, fit."""
    m = make_manager()
    s = run_to_review(
        m,
        CreateSession(device="sim:?operator=human&speed=40&seed=2", plan="box18", warmup_s=5),
        timeout=90,
    )
    snap = s.snapshot()
    assert snap["progress"]["poses_done"] == 18
    log = s.driver._operator.log
    assert len(log) >= 17
    per_pose = np.diff([e["t_prompt"] for e in log])
    # react ~1 s + a 45-60° turn + the 3 s hold at least; the upper bound is loose
    # because at 40x a loaded machine's session lags the device clock
    assert 4.9 < np.median(per_pose) < 15.0
    assert all(e["turn_deg"] <= 61.0 for e in log)  # nearest open box pose: short turns


def test_adaptive_plan_stops_at_its_target_and_the_fit_meets_it(make_manager, tmp_path):
    """A guided plan with target_std: the session fits as soon as the guide predicts
    the target (Guide.complete), with named poses prompted by name, and the fit's own
    1σ then meets the target.
    Prompts by name need the session to call Guide.prompt (the lead's wiring)."""
    src = (Path(__file__).resolve().parents[2] / "configs" / "plans" / "guided.toml").read_text()
    text = "\n".join(
        "target_std = { misalignment = 1.2e-4, scale = 1e-4, bias = 6e-4 }"
        if line.startswith("target_std")
        else line
        for line in src.splitlines()
    )
    (tmp_path / "quick.toml").write_text(text.replace('name = "guided"', 'name = "quick"'))
    m = make_manager(plans_dir=tmp_path)
    s = run_to_review(
        m,
        CreateSession(device="sim:?operator=human&speed=40&seed=5", plan="quick", warmup_s=5),
        timeout=90,
    )
    snap = s.snapshot()
    done = snap["progress"]["poses_done"]
    assert 12 <= done < 20  # not the 24 of a fixed count, not the plan's limit
    targets = [e["target"] for e in s.events.history() if e["type"] == "prompt" and e["target"]]
    box = np.array([t.gravity for t in box_poses()])
    assert len(targets) >= done - 1
    # every prompt is a named box pose (targets are rounded to 1e-6 in events)
    assert (np.max(np.array(targets) @ box.T, axis=1) > 1 - 1e-5).all()
    # the guide counts each pose's whole still interval, as the fit does: its last
    # prediction is the fit's own Cramér-Rao 1σ (the fit's reported 1σ is that times
    # max(1, √(χ²/dof)) of the pose means, dof = poses − 9: divided out here)
    res = s.result()
    q = res["quality"]
    birge = q["accel_fit_sigma"] / q["accel_noise_sigma"]
    crb = {k: max(v) / birge for k, v in res["accelerometer"]["std"].items()}
    predicted = snap["uncertainty"]["std"]
    for group in ("misalignment", "scale", "bias"):
        assert 0.8 < crb[group] / predicted[group] < 1.25, (group, crb, predicted)
    assert crb["misalignment"] <= 1.2e-4 * 1.05
    assert crb["scale"] <= 1e-4 * 1.05
    assert crb["bias"] <= 6e-4 * 1.05
