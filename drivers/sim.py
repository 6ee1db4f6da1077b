"""``sim:``: the embedded simulated IMU running the station's own firmware, in process.

Device string options (all optional)::

    sim:?seed=3&speed=5&rate=400&warmup=35&hold=5&noise=1&scripted=1&repeat=1
        &unplug_after=120&refuse=ACC_OFF_X,GYR_M11&mismatch=ACC_M22&silent=ACC_M33
        &thermal=ramp&thermal_from=5&thermal_to=45&thermal_rate=1

* ``seed`` (0): the device's intrinsics, trajectory and noise; ``rate`` (100 Hz);
  ``speed`` (1): device clock / wall clock; ``batch_ms`` (10): device time per batch.
* ``warmup`` (35 s) initial still period; ``hold`` (5.5 s) still time per pose;
  ``move`` (2 s) time per motion; ``scripted`` (1): pose by itself, else hold
  still until :meth:`SimDriver.follow_prompt` asks for a pose; ``repeat`` (0): the
  first N times the operator holds a new pose, he then goes back to the previous one
  (the still start at first) and holds it again (the station refuses it as too
  close), then takes the next prompted pose.
* ``noise`` (1): multiplies the default white noise (0.01 m/s², 0.002 rad/s).
* ``thermal`` (off): ``ramp`` (chamber: ``thermal_from`` °C, ``thermal_soak`` s, then
  ``thermal_rate`` °C/min to ``thermal_to``) or ``selfheat`` (exponential approach,
  ``thermal_tau`` s): the temperature channel follows it and the offsets (and accel
  scale) follow known curves plus drift; truth in ``driver.thermal.truth`` (IMU 0) and
  ``driver.thermals[i].truth`` (every IMU: the same temperature profile, its own curves; ``driver.extra_thermal``
  is ``thermals[1:]``).
  With ``thermal`` the firmware also holds a thermal compensation in ArduPilot's layout
  (``INS_TCAL{n}_*``, n = IMU instance + 1; drivers/thermal_convention.py) and applies it
  the way ArduPilot does, on the raw reading before the matrix and offset;
  :meth:`SimDriver.set_temperature` drives the chamber from a test.
* ``operator=human``: a person following the prompts instead (drivers/simulated/operator.py:
  ``react`` 1 s, ``turn_rate`` 90 °/s peak, ``miss`` 0°, ``tremor`` 0.02°, ``start=level``);
  starts level and holds until prompted (no scripted poses, no fixed warm-up).
* fault injection: ``unplug_after`` device seconds (``replug_s`` wall s until it can be
  opened again: a cable pulled and put back); ``refuse`` (writes of these
  parameters are refused with a reason); ``mismatch`` (the device stores a
  different value than written); ``silent`` (writes get no answer: DeviceTimeout).
* fixture: ``fixture=NAME`` mounts the device in the simulated fixture NAME
  (:mod:`drivers.simulated.fixture`; every device naming it shares its motion),
  ``mount=w,x,y,z`` the slot's rotation body → fixture (scalar-first quaternion,
  default identity); the first device creates the fixture with its ``speed``,
  ``pace`` (robot | human), ``follow`` (prompt | command) and ``move``.
  ``warmup``, ``hold``, ``scripted`` and ``repeat`` do not apply: the fixture moves.

The firmware stores the *full* model (:class:`StationConvention`) and streams
output corrected with its current parameters; the driver un-applies them
unless :meth:`SimDriver.set_corrected_output` is on. Parameters live in the
driver instance: a write is volatile until :meth:`SimDriver.save_params`;
re-opening (a reboot) restores the saved values.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable, Iterator
from typing import ClassVar

import numpy as np

from drivers.base import DeviceInfo, Driver, ImuInfo, SampleBatch
from drivers.convention import Correction, MatrixOffsetConvention, SensorName
from drivers.device_string import BadDeviceString, DeviceSpec
from drivers.errors import (
    DeviceDisconnected,
    DeviceNotFound,
    DeviceTimeout,
    UnknownParameter,
    UnsupportedOperation,
    WriteMismatch,
    WriteRefused,
)

FIRMWARE = "station-sim 0.1"
AXES = "XYZ"


# ----------------------------------------------------------------- convention
class StationConvention(MatrixOffsetConvention):
    """The station's own firmware: it holds the full model as a matrix and an offset.

    ``a_body = M_a @ (a_raw - o_a)`` and ``w_body = M_g @ (w_raw - o_g)`` (DESIGN
    section 3's ``matrix`` and ``offset``), in SI units. Parameters:
    ``ACC_M11``..``ACC_M33`` (row i, column j of M_a, dimensionless),
    ``ACC_OFF_X/Y/Z`` (o_a, m/s²), ``GYR_M11``..``GYR_M33``, ``GYR_OFF_X/Y/Z``
    (o_g, rad/s). Defaults: identity and zero. No reboot needed. Limits:
    diagonal 0.5..1.5, off-diagonal ±0.2, offsets ±5 m/s² and ±1 rad/s.
    """

    name = "station"
    reboot_required = False
    PREFIX: ClassVar[dict[str, str]] = {"accel": "ACC", "gyro": "GYR"}

    def __init__(self, instance: int = 0) -> None:
        #: IMU instance: 0 holds ACC_*/GYR_*, instance n ≥ 1 ACC{n+1}_*/GYR{n+1}_*
        self.instance = int(instance)

    def _prefix(self, sensor: SensorName) -> str:
        base = self.PREFIX[sensor]
        return base if self.instance == 0 else f"{base}{self.instance + 1}"

    def matrix_names(self, sensor: SensorName) -> list[str]:
        prefix = self._prefix(sensor)
        return [f"{prefix}_M{i}{j}" for i in range(1, 4) for j in range(1, 4)]

    def offset_names(self, sensor: SensorName) -> list[str]:
        return [f"{self._prefix(sensor)}_OFF_{a}" for a in AXES]


def same_float32(a: float, b: float) -> bool:
    """Whether two values are equal as the float32 a device stores."""
    return bool(np.float32(a) == np.float32(b)) or abs(a - b) <= 1e-7 * max(1.0, abs(a))


# ------------------------------------------------------------------- firmware
class StationFirmware:
    """Parameter semantics of the station's firmware, shared by the in-process
    ``sim:`` device and the simulated serial peer.

    Values are stored as float32. ``refuse``/``mismatch``/``silent`` name
    parameters for fault injection (see the module docstring).
    """

    def __init__(
        self,
        refuse: Iterable[str] = (),
        mismatch: Iterable[str] = (),
        silent: Iterable[str] = (),
        instance: int = 0,
        thermal: bool = False,
    ) -> None:
        self.convention = StationConvention(instance)
        self.instance = int(instance)
        self._limits = self.convention.limits()
        defaults = dict(self.convention.defaults())
        if thermal:  # the thermal compensation, ArduPilot's INS_TCAL{n}_* (disabled)
            from drivers.thermal_convention import ardupilot_names, thermal_param_ranges

            names = ardupilot_names(self.instance + 1)
            defaults.update({n: 0.0 for n in names})
            self._limits.update(thermal_param_ranges("ardupilot", names))
        #: names of the thermal parameters (empty: no thermal compensation)
        self.thermal_names = [n for n in defaults if n.startswith("INS_TCAL")]
        self.saved = {k: float(np.float32(v)) for k, v in defaults.items()}
        self.params = dict(self.saved)
        self.refuse = set(refuse)
        self.mismatch = set(mismatch)
        self.silent = set(silent)
        self.saves = 0
        self._correction = self.convention.correction(self.params)

    def get(self, name: str) -> float:
        try:
            return self.params[name]
        except KeyError:
            raise UnknownParameter(name) from None

    def set(self, name: str, value: float) -> float:
        """Store ``value`` (as float32) and return the stored value.

        Raises UnknownParameter, WriteRefused (with the device's reason).
        """
        if name not in self.params:
            raise UnknownParameter(name)
        if name in self.refuse:
            raise WriteRefused(name, value, "parameter is write-protected")
        lo, hi = self._limits[name]
        if not np.isfinite(value) or not lo <= value <= hi:
            raise WriteRefused(name, value, f"out of range [{lo:g}, {hi:g}]")
        stored = float(np.float32(value))
        if name in self.mismatch:
            stored = float(np.float32(value * 0.5 + 0.25))  # a firmware bug: stores a wrong value
        self.params[name] = stored
        self._correction = self.convention.correction(self.params)
        return stored

    def save(self) -> None:
        self.saved = dict(self.params)
        self.saves += 1

    def reboot(self) -> None:
        """Unsaved values are lost."""
        self.params = dict(self.saved)
        self._correction = self.convention.correction(self.params)

    @property
    def correction(self) -> Correction:
        return self._correction

    def thermal_params(self) -> dict[str, float]:
        """The thermal compensation parameters now (empty without ``thermal``)."""
        return {n: self.params[n] for n in self.thermal_names}

    def output(
        self, accel: np.ndarray, gyro: np.ndarray, temp: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """What the firmware streams: raw (n, 3) SI samples corrected with its params
        (the thermal compensation first, on the raw reading, as ArduPilot's
        AP_InertialSensor_Backend.cpp _rotate_and_correct_accel: correct_accel, then offsets)."""
        if temp is not None and self.thermal_names:
            accel, gyro = thermal_shift(self.thermal_params(), self.instance, accel, gyro, temp, -1)
        return self._correction.apply(accel, gyro)


def thermal_shift(
    params: dict[str, float],
    instance: int,
    accel: np.ndarray,
    gyro: np.ndarray,
    temp: np.ndarray,
    sign: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Add ``sign`` × the thermal correction of IMU ``instance`` (ArduPilot layout; no
    CALTEMP term: the sim holds none) to raw (n, 3) samples at ``temp`` (n,) °C."""
    from drivers.thermal_convention import thermal_offset

    if not params or int(params.get(f"INS_TCAL{instance + 1}_ENABLE", 0)) != 1:
        return accel, gyro
    n = instance + 1
    da = thermal_offset("ardupilot", params, n, "accelerometer", temp)
    dg = thermal_offset("ardupilot", params, n, "gyroscope", temp)
    return accel + sign * da, gyro + sign * dg


def name_list(text: str | None) -> list[str]:
    return [x.strip() for x in (text or "").split(",") if x.strip()]


# --------------------------------------------------------------------- driver
class SimDriver(Driver):
    """The embedded simulated IMU (see the module docstring for options)."""

    scheme = "sim"

    def __init__(self, spec: DeviceSpec) -> None:
        super().__init__(spec)
        o = spec
        self.seed = o.opt_int("seed", 0)
        self.rate_hz = o.opt_float("rate", 100.0)
        self.speed = o.opt_float("speed", 1.0)
        self.batch_s = o.opt_float("batch_ms", 10.0) / 1000.0
        self.unplug_after = o.opt_float("unplug_after", float("inf"))
        #: wall s the device stays away after ``unplug_after`` before it can be opened again
        self.replug_s = o.opt_float("replug_s", 0.0)
        self._unplugged_wall = 0.0
        if self.rate_hz <= 0 or self.speed <= 0 or self.batch_s <= 0:
            raise BadDeviceString(
                f"rate, speed and batch_ms must be positive in {spec.text!r}",
                hint="e.g. sim:?rate=200&speed=5",
            )
        self.n_imus = o.opt_int("imus", 1)
        if not 1 <= self.n_imus <= 4:
            raise BadDeviceString(f"imus={self.n_imus}: the sim device has 1 to 4 IMUs")
        faults = (
            name_list(o.opt("refuse")),
            name_list(o.opt("mismatch")),
            name_list(o.opt("silent")),
        )
        #: one firmware parameter set per IMU (instance n ≥ 1: ACC{n+1}_*, GYR{n+1}_*)
        thermal = bool(o.opt("thermal"))
        self.firmwares = [
            StationFirmware(*faults, instance=i, thermal=thermal) for i in range(self.n_imus)
        ]
        self.firmware = self.firmwares[0]
        self.extra_imus: list = []  # SimulatedImu of instances 1.. (same motion, own errors)
        #: per extra IMU with thermal=: its own thermal truth on the same profile (else None)
        self.extra_thermal: list = []
        self.param_timeout = o.opt_float("param_timeout", 0.05)
        self._corrected = False
        self._lock = threading.RLock()  # params vs. the stream
        self._device = None
        self._open = False
        self._unplugged = False
        self._known_correction = self.firmware.correction
        self._known = [fw.correction for fw in self.firmwares]
        self._known_thermal = [fw.thermal_params() for fw in self.firmwares]
        self.thermal = None  # ThermalModel of IMU 0 with thermal=ramp|selfheat (set at build)
        self.thermals: list = []  # one ThermalModel per IMU (same profile, own truth)
        self._operator = None  # drivers.simulated.operator.HumanOperator with operator=human

    # ---------------------------------------------------------------- lifecycle
    def _build_device(self, rate_hz: float) -> None:
        from drivers.simulated.device import OperatorConfig, SimulatedDevice
        from drivers.simulated.operator import operator_from_options
        from drivers.simulated.physics import NoiseModel

        o = self.spec
        try:
            self._operator = operator_from_options(o.options, self.seed)
        except ValueError as exc:
            raise BadDeviceString(f"{exc} in {o.text!r}", hint="e.g. sim:?operator=human") from None
        if o.opt("fixture"):
            self._build_mounted(rate_hz)
            return
        hold = o.opt_float("hold", 5.5)
        move = o.opt_float("move", 2.0)
        noise = o.opt_float("noise", 1.0)
        operator = OperatorConfig(
            warmup_s=o.opt_float("warmup", 35.0),
            hold_s=(hold, hold * 1.1),
            move_s=(move * 0.8, move * 1.2),
            scripted=o.opt_int("scripted", 1) != 0 and self._operator is None,
            repeat=max(0, o.opt_int("repeat", 0)),
        )
        self._device = SimulatedDevice(
            seed=self.seed,
            rate_hz=rate_hz,
            speed=self.speed,
            noise=NoiseModel(acc_std=0.01 * noise, gyro_std=0.002 * noise),
            operator=operator,
        )
        if self._operator is not None:
            self._operator.attach(self._device)
        self.rate_hz = rate_hz
        # thermal=ramp|selfheat: a temperature channel and offsets that follow it (truth:
        # self.thermal.truth); see drivers/simulated/thermal.py ThermalModel.from_options
        from drivers.simulated.thermal import ThermalModel

        self.thermal = ThermalModel.from_options(o.options, self.seed)
        self.thermals = []
        if self.thermal is not None:  # IMUs 1..: their own curves, the same chamber
            self.thermals = [self.thermal] + [
                ThermalModel.from_options(o.options, self.seed * 1000 + 101 * i)
                for i in range(1, self.n_imus)
            ]
        self._build_extra_imus(rate_hz, NoiseModel(acc_std=0.01 * noise, gyro_std=0.002 * noise))

    def _build_mounted(self, rate_hz: float) -> None:
        """The device sits in a slot of a simulated fixture (module docstring)."""
        from drivers.simulated.fixture import MountedDevice, get_fixture, quat_to_rotation
        from drivers.simulated.physics import NoiseModel

        o = self.spec
        name = str(o.opt("fixture"))
        try:
            parts = [float(x) for x in (o.opt("mount") or "1,0,0,0").split(",")]
            mount = quat_to_rotation(parts)
        except ValueError:
            raise BadDeviceString(
                f"mount={o.opt('mount')!r} in {o.text!r} is not a quaternion w,x,y,z",
                hint="e.g. mount=1,0,0,0 (upright) or mount=0,1,0,0 (upside down about x)",
            ) from None
        try:
            fixture = get_fixture(
                name,
                speed=self.speed,
                pace=o.opt("pace") or "robot",
                follow=o.opt("follow") or "prompt",
                move_s=o.opt_float("move", 2.0),
                seed=o.opt_int("fixture_seed", 0),
            )
        except ValueError as exc:
            raise BadDeviceString(
                f"fixture {name!r}: {exc}",
                hint="every device of a fixture runs at its speed; pace is robot or human, "
                "follow is prompt or command",
            ) from None
        noise = o.opt_float("noise", 1.0)
        model = NoiseModel(acc_std=0.01 * noise, gyro_std=0.002 * noise)
        self._device = MountedDevice(fixture, mount, seed=self.seed, rate_hz=rate_hz, noise=model)
        self.rate_hz = rate_hz
        self._build_extra_imus(rate_hz, model)

    def _build_extra_imus(self, rate_hz: float, noise_model) -> None:
        """IMUs 1.. of a board: the same motion as IMU 0, their own errors and noise."""
        from drivers.simulated.physics import ImuIntrinsics, SimulatedImu

        dev = self._device
        self.extra_imus = []
        # same temperature profile as IMU 0, each sensor its own thermal truth (built with
        # IMU 0's in _build_device)
        self.extra_thermal = (
            list(self.thermals[1:]) if self.thermals else [None] * (self.n_imus - 1)
        )
        for i in range(1, self.n_imus):
            rng = np.random.default_rng([self.seed, i])
            self.extra_imus.append(
                SimulatedImu(
                    ImuIntrinsics.random(rng),
                    dev.schedule,
                    rate_hz,
                    noise_model,
                    dev.gravity,
                    seed=int(rng.integers(2**31)),
                )
            )

    def open(self) -> DeviceInfo:
        with self._lock:
            if self._device is None:
                self._build_device(self.rate_hz)
            elif not self._open:
                for fw in self.firmwares:
                    fw.reboot()  # re-plugged: unsaved params are gone
                self._known_correction = self.firmware.correction
                self._known = [fw.correction for fw in self.firmwares]
                self._known_thermal = [fw.thermal_params() for fw in self.firmwares]
            if self._unplugged:
                away = time.monotonic() - self._unplugged_wall
                if away < self.replug_s:
                    raise DeviceNotFound(
                        f"sim device still unplugged ({away:.1f} of {self.replug_s:g} s)",
                        hint="plug it back in",
                    )
                self.unplug_after = float("inf")  # plugged back in: the fault happened once
            self._open = True
            self._unplugged = False
        self.info = DeviceInfo(
            kind="sim",
            unique_id=f"SIM-{self.seed}",
            firmware=FIRMWARE,
            name="simulated IMU (station firmware)",
            details={"rate_hz": self.rate_hz, "speed": self.speed, "simulated": True},
            imus=[]
            if self.n_imus == 1
            else [
                ImuInfo(
                    i,
                    accel_id=0x10000 + 17 * (self.seed + 1) + i,
                    gyro_id=0x20000 + i,
                    name=f"sim IMU {i + 1}",
                    source=f"sim stream {i}",
                )
                for i in range(self.n_imus)
            ],
        )
        return self.info

    def close(self) -> None:
        self._stop.set()
        self._open = False

    @property
    def device(self):  # the SimulatedDevice (truth for tests and demos)
        if self._device is None:
            raise DeviceDisconnected("sim device is not open", hint="call open() first")
        return self._device

    # ---------------------------------------------------------------- streaming
    def start(self, rate_hz: float | None = None) -> None:
        if self._device is None:
            raise DeviceDisconnected("sim device is not open", hint="call open() first")
        if (
            rate_hz
            and "rate" not in self.spec.options
            and self._device.imu.index == 0
            and rate_hz != self.rate_hz
        ):
            self._build_device(float(rate_hz))  # nothing streamed yet: honour the request
        super().start(rate_hz)

    def _read_batches(self, rate_hz: float | None) -> Iterator[SampleBatch]:
        dev = self.device
        dev.reset_clock()
        wall_step = max(self.batch_s / self.speed, 0.002)
        next_wall = time.monotonic()
        while not self._stop.is_set():
            if not self._open:
                raise DeviceDisconnected("sim device was closed")
            next_wall += wall_step
            delay = next_wall - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_wall = time.monotonic()  # fell behind: do not try to catch up in bursts
            with self._lock:
                if self._operator is not None:
                    self._operator.tick(dev)
                s = dev.due_samples()
                t = s["t"]
                if self.thermal is not None:
                    s["accel"], s["gyro"], s["temp"] = self.thermal.apply(
                        t, s["accel"], s["gyro"], -dev.intrinsics.acc_bias
                    )
                cut = t < self.unplug_after
                if not cut.all():
                    self._unplugged = True
                    self._unplugged_wall = time.monotonic()
                temp0 = s["temp"][cut]
                acc, gyr = self.firmware.output(s["accel"][cut], s["gyro"][cut], temp0)
                corrected = self._corrected  # one verdict per batch (lock held)
                if not corrected:
                    acc, gyr = self._known_correction.unapply(acc, gyr)
                    acc, gyr = thermal_shift(self._known_thermal[0], 0, acc, gyr, temp0, 1)
                extra = []
                for i, imu in enumerate(self.extra_imus, start=1):
                    e = imu.sample(len(t))  # same instants as IMU 0 (same rate and schedule)
                    if self.thermals:
                        e["accel"], e["gyro"], e["temp"] = self.thermals[i].apply(
                            e["t"], e["accel"], e["gyro"], -imu.intrinsics.acc_bias
                        )
                    fw = self.firmwares[i]
                    et = e["temp"][cut]
                    ea, eg = fw.output(e["accel"][cut], e["gyro"][cut], et)
                    if not corrected:
                        ea, eg = self._known[i].unapply(ea, eg)
                        ea, eg = thermal_shift(self._known_thermal[i], i, ea, eg, et, 1)
                    extra.append(SampleBatch(e["t"][cut], ea, eg, et, i, corrected))
            if cut.any():
                yield SampleBatch(t[cut], acc, gyr, s["temp"][cut], corrected=corrected)
                for batch in extra:
                    self._emit(batch)
            if self._unplugged:
                raise DeviceDisconnected(
                    f"sim device unplugged at t={self.unplug_after:.2f} s (device clock)",
                    hint="plug it back in and reconnect",
                )

    # --------------------------------------------------------------- parameters
    def _check_link(self) -> None:
        if not self._open or self._unplugged:
            raise DeviceDisconnected("sim device is not connected", hint="reconnect the device")

    def _firmware_of(self, name: str) -> StationFirmware:
        for fw in self.firmwares:
            if name in fw.params:
                return fw
        return self.firmware  # raises UnknownParameter on use

    def get_param(self, name: str) -> float:
        self._check_link()
        return self._firmware_of(name).get(name)

    def set_param(self, name: str, value: float) -> float:
        self._check_link()
        value = float(value)
        if name in self.firmware.silent:
            time.sleep(self.param_timeout * 3)  # three tries, no answer
            raise DeviceTimeout(
                f"no answer to the write of {name} after 3 tries",
                hint="check the connection; the value on the device is unchanged or unknown",
            )
        with self._lock:
            fw = self._firmware_of(name)
            stored = fw.set(name, value)
            self._known_correction = self.firmware.correction
            self._known = [f.correction for f in self.firmwares]
            self._known_thermal = [f.thermal_params() for f in self.firmwares]
        if not same_float32(stored, value):
            raise WriteMismatch(name, value, stored)
        return stored

    def save_params(self) -> None:
        self._check_link()
        for fw in self.firmwares:
            fw.save()

    def list_params(self) -> dict[str, float]:
        self._check_link()
        out: dict[str, float] = {}
        for fw in self.firmwares:
            out.update(fw.params)
        return out

    # ------------------------------------------------------------------- extras
    def set_corrected_output(self, corrected: bool) -> None:
        with self._lock:
            self._corrected = bool(corrected)

    def convention(self, imu: int = 0) -> StationConvention:
        return self.firmwares[imu].convention

    def thermal_firmware(self, imu: int = 0) -> str | None:
        """With ``thermal``: the sim holds ArduPilot's INS_TCAL{n}_* (module docstring)."""
        return "ardupilot" if self.firmwares[imu].thermal_names else None

    def set_temperature(self, target_c: float, rate_c_per_min: float | None = None) -> None:
        """Drive the simulated chamber: from the temperature now, ramp at
        ``rate_c_per_min`` (default: the profile's rate) to ``target_c`` and hold there."""
        from dataclasses import replace

        with self._lock:
            if not self.thermals:
                raise UnsupportedOperation("the sim device has no temperature (thermal=ramp)")
            t_now = self.device.imu.time
            for model in self.thermals:
                p = model.profile
                now = float(p.true_temperature(np.array([t_now]))[0])
                model.profile = replace(
                    p,
                    kind="ramp",
                    start=now,
                    end=float(target_c),
                    rate=float(rate_c_per_min or p.rate),
                    soak_s=t_now,
                )

    def follow_prompt(self, target_gravity: np.ndarray | None) -> None:
        if self._operator is not None:
            self._operator.prompt(self.device, target_gravity)
        else:
            self.device.request_pose(target_gravity)
