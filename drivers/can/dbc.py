"""A custom CAN IMU described by a DBC file plus a TOML mapping (``configs/can/imu.toml``).

The mapping names the DBC signals that are accel x/y/z, gyro x/y/z,
temperature and the device timestamp, the frames that make up one sample
(each carrying the same wrapping counter; the last one completes the sample),
the units of each quantity (converted to SI here, in :data:`UNITS`, and
nowhere else), and the parameter frames: a request frame (op, id, value) and
an acknowledge frame (op, id, value now held, status).

Decoding is vectorised: frames are collected as raw bytes and each signal is
extracted for a whole batch with numpy bit operations (little-endian signals;
big-endian ones fall back to cantools frame by frame).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cantools
import numpy as np

from drivers.errors import DriverError
from drivers.units import DEG, MILLI_G, MILLIRAD, STANDARD_GRAVITY

#: unit name → (scale, offset) to SI: m/s², rad/s, °C, and µs for timestamps
UNITS: dict[str, dict[str, tuple[float, float]]] = {
    "accel": {
        "m/s^2": (1.0, 0.0),
        "m/s2": (1.0, 0.0),
        "g": (STANDARD_GRAVITY, 0.0),
        "mg": (MILLI_G, 0.0),
    },
    "gyro": {
        "rad/s": (1.0, 0.0),
        "mrad/s": (MILLIRAD, 0.0),
        "deg/s": (DEG, 0.0),
        "mdeg/s": (DEG * 1e-3, 0.0),
    },
    "temperature": {"degC": (1.0, 0.0), "C": (1.0, 0.0), "K": (1.0, -273.15)},
    "timestamp": {"us": (1.0, 0.0), "ms": (1e3, 0.0), "s": (1e6, 0.0)},
}

DEFAULT_UNITS = {"accel": "m/s^2", "gyro": "rad/s", "temperature": "degC", "timestamp": "us"}


class MappingError(DriverError):
    """The DBC file or its TOML mapping cannot be used as given."""

    code = "bad_can_mapping"


@dataclass
class ParamFrames:
    request: Any  # cantools Message
    ack: Any
    request_signals: dict[str, str]  # op, id, value
    ack_signals: dict[str, str]  # op, id, value, status
    ops: dict[str, int]
    status: dict[str, int]
    ids: dict[str, int]
    names: dict[int, str] = field(default_factory=dict)


@dataclass
class DbcMapping:
    """A loaded DBC + mapping. See ``configs/can/imu.toml`` for the format."""

    db: Any  # cantools Database
    kind: str
    name: str
    frames: list[Any]  # cantools Messages of one sample, in sending order
    counters: list[str]  # counter signal of each frame
    counter_modulo: int
    timestamp_bits: int
    accel: list[str]
    gyro: list[str]
    temperature: str | None
    timestamp: str
    units: dict[str, tuple[float, float]]
    params: ParamFrames | None
    identity: dict[str, str]
    source: str = ""

    @classmethod
    def load(cls, map_path: str | Path, dbc_path: str | Path | None = None) -> DbcMapping:
        """Read the mapping TOML (and the DBC it names, or ``dbc_path``). Raises MappingError."""
        map_path = Path(map_path)
        try:
            cfg = tomllib.loads(map_path.read_text(encoding="utf-8"))
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise MappingError(
                f"cannot read the CAN mapping {map_path}: {exc}",
                hint="pass map=PATH to a TOML file like configs/can/imu.toml",
            ) from None
        dbc = Path(dbc_path) if dbc_path else None
        if dbc is None:
            if "dbc" not in cfg:
                raise MappingError(f"{map_path} names no dbc file", hint='add dbc = "imu.dbc"')
            dbc = map_path.parent / cfg["dbc"]
        try:
            db = cantools.database.load_file(str(dbc))
        except (OSError, cantools.database.UnsupportedDatabaseFormatError, ValueError) as exc:
            raise MappingError(f"cannot read the DBC file {dbc}: {exc}") from None
        try:
            return cls._from_config(db, cfg, str(map_path))
        except (KeyError, TypeError, ValueError) as exc:
            raise MappingError(
                f"{map_path} does not fit {dbc.name}: {exc}",
                hint="every frame and signal the mapping names must exist in the DBC file",
            ) from None

    @classmethod
    def _from_config(cls, db: Any, cfg: dict[str, Any], source: str) -> DbcMapping:
        sample = cfg["sample"]
        frames = [db.get_message_by_name(n) for n in sample["frames"]]
        counters = [sample["counters"][m.name] for m in frames]
        sig = sample["signals"]
        units_cfg = sample.get("units", {})
        units = {}
        for quantity in ("accel", "gyro", "temperature", "timestamp"):
            unit = units_cfg.get(quantity, DEFAULT_UNITS[quantity])
            if unit not in UNITS[quantity]:
                raise ValueError(
                    f"unit {unit!r} for {quantity} is not one of {', '.join(UNITS[quantity])}"
                )
            units[quantity] = UNITS[quantity][unit]
        mapping = cls(
            db=db,
            kind=str(cfg.get("kind", "canimu")),
            name=str(cfg.get("name", "")),
            frames=frames,
            counters=counters,
            counter_modulo=int(sample.get("counter_modulo", 256)),
            timestamp_bits=int(sample.get("timestamp_bits", 32)),
            accel=list(sig["accel"]),
            gyro=list(sig["gyro"]),
            temperature=sig.get("temperature"),
            timestamp=sig["timestamp"],
            units=units,
            params=None,
            identity=dict(cfg.get("identity", {})),
            source=source,
        )
        if len(mapping.accel) != 3 or len(mapping.gyro) != 3:
            raise ValueError("accel and gyro each need three signals (x, y, z)")
        for name in [*mapping.accel, *mapping.gyro, mapping.timestamp, *counters] + (
            [mapping.temperature] if mapping.temperature else []
        ):
            mapping.frame_of(name)  # raises KeyError when absent
        if "params" in cfg:
            p = cfg["params"]
            params = ParamFrames(
                request=db.get_message_by_name(p["request"]),
                ack=db.get_message_by_name(p["ack"]),
                request_signals=dict(p["request_signals"]),
                ack_signals=dict(p["ack_signals"]),
                ops={k: int(v) for k, v in p["ops"].items()},
                status={k: int(v) for k, v in p["status"].items()},
                ids={k: int(v) for k, v in p["ids"].items()},
            )
            params.names = {v: k for k, v in params.ids.items()}
            for key in ("op", "id", "value"):
                params.request.get_signal_by_name(params.request_signals[key])
            for key in ("op", "id", "value", "status"):
                params.ack.get_signal_by_name(params.ack_signals[key])
            mapping.params = params
        return mapping

    def frame_of(self, signal: str) -> int:
        """Index into :attr:`frames` of the frame carrying ``signal``."""
        for i, msg in enumerate(self.frames):
            if any(s.name == signal for s in msg.signals):
                return i
        raise KeyError(f"no sample frame carries signal {signal!r}")

    def frame_index(self) -> dict[int, int]:
        """CAN frame id → index into :attr:`frames`."""
        return {m.frame_id: i for i, m in enumerate(self.frames)}


# ---------------------------------------------------------------- vectorised
def frames_to_u64(data: list[bytes]) -> np.ndarray:
    """(n,) uint64: each frame's first 8 data bytes as a little-endian integer (zero-padded)."""
    buf = b"".join(bytes(d[:8]).ljust(8, b"\0") for d in data)
    return np.frombuffer(buf, dtype="<u8").astype(np.uint64)


def extract_signal(
    signal: Any, words: np.ndarray, data: list[bytes] | None = None, message: Any = None
) -> np.ndarray:
    """Physical values (n,) float64 of one cantools signal from frames packed as :func:`frames_to_u64`.

    ``data`` (the raw frames) and ``message`` (the cantools Message) are needed
    only for big-endian signals, decoded by cantools frame by frame.
    """
    n = len(words)
    if signal.byte_order != "little_endian":
        if data is None or message is None:
            raise ValueError(f"big-endian signal {signal.name} needs the raw frames")
        out = np.empty(n)
        for i, d in enumerate(data):  # rare: big-endian DBC signals only
            decoded = message.decode(bytes(d), decode_choices=False, allow_truncated=True)
            out[i] = float(decoded.get(signal.name, np.nan))
        return out
    length = int(signal.length)
    mask = np.uint64((1 << length) - 1) if length < 64 else np.uint64(0xFFFFFFFFFFFFFFFF)
    raw = (words >> np.uint64(signal.start)) & mask
    if signal.is_float:
        if length == 32:
            # random payloads hold signalling NaNs, which warn when widened; they
            # stay NaN and are counted as bad samples downstream
            with np.errstate(invalid="ignore"):
                value = raw.astype(np.uint32).view(np.float32).astype(np.float64)
        else:
            value = raw.view(np.float64).copy()
    elif signal.is_signed:
        ival = raw.astype(np.int64)
        if length < 64:
            ival = np.where(ival >= (1 << (length - 1)), ival - (1 << length), ival)
        value = ival.astype(np.float64)
    else:
        value = raw.astype(np.float64)
    return value * float(signal.scale) + float(signal.offset)


@dataclass
class DbcSamples:
    """Decoded samples; shapes (n,) and (n, 3), SI units, timestamps in raw device µs."""

    timestamp_us: np.ndarray  # int64, not yet unwrapped
    counter: np.ndarray  # int64
    accel: np.ndarray
    gyro: np.ndarray
    temp: np.ndarray | None


class DbcSampleDecoder:
    """Turns the sample frames of a batch (in arrival order) into samples.

    A sample is the last frame of :attr:`DbcMapping.frames` (the anchor) plus,
    for every other frame, the latest one of its kind since the previous
    anchor with the same counter. Incomplete samples are dropped (the counter
    jump counts them as lost); frames after the last anchor wait for the next
    batch. Frames shorter than their DBC length are counted as malformed.
    """

    def __init__(self, mapping: DbcMapping) -> None:
        self.m = mapping
        self._pending: list[tuple[int, bytes]] = []
        self.malformed = 0
        self._counter_sig = [
            m.get_signal_by_name(c) for m, c in zip(mapping.frames, mapping.counters, strict=True)
        ]
        self._fields: list[tuple[str, int, Any]] = []  # (quantity key, frame index, signal)
        for key, names in (("accel", mapping.accel), ("gyro", mapping.gyro)):
            for axis, name in enumerate(names):
                idx = mapping.frame_of(name)
                self._fields.append(
                    (f"{key}{axis}", idx, mapping.frames[idx].get_signal_by_name(name))
                )
        idx = mapping.frame_of(mapping.timestamp)
        self._fields.append(
            ("time", idx, mapping.frames[idx].get_signal_by_name(mapping.timestamp))
        )
        if mapping.temperature:
            idx = mapping.frame_of(mapping.temperature)
            self._fields.append(
                ("temp", idx, mapping.frames[idx].get_signal_by_name(mapping.temperature))
            )

    def reset(self) -> None:
        self._pending = []

    def decode(self, items: list[tuple[int, bytes]]) -> DbcSamples:
        """``items``: (frame index, data) in arrival order."""
        items = self._pending + items
        self._pending = []
        lengths = [m.length for m in self.m.frames]
        good = [(k, d) for k, d in items if len(d) >= lengths[k]]
        self.malformed += len(items) - len(good)
        kinds = np.fromiter((k for k, _ in good), dtype=np.int64, count=len(good))
        anchor = len(self.m.frames) - 1
        anchor_pos = np.flatnonzero(kinds == anchor)
        if len(anchor_pos) == 0:
            self._pending = good[-4 * len(self.m.frames) :]  # bounded wait
            return _empty(self.m.temperature is not None)
        self._pending = good[int(anchor_pos[-1]) + 1 :]
        prev_anchor = np.concatenate([[-1], anchor_pos[:-1]])
        data_by_kind: list[list[bytes]] = []
        pos_by_kind: list[np.ndarray] = []
        words_by_kind: list[np.ndarray] = []
        for k in range(len(self.m.frames)):
            pos = np.flatnonzero(kinds == k)
            data = [good[i][1] for i in pos]
            pos_by_kind.append(pos)
            data_by_kind.append(data)
            words_by_kind.append(frames_to_u64(data))
        frames = self.m.frames
        counters = [
            extract_signal(sig, words_by_kind[k], data_by_kind[k], frames[k]).astype(np.int64)
            for k, sig in enumerate(self._counter_sig)
        ]
        n = len(anchor_pos)
        pick: list[np.ndarray] = [np.empty(0, np.int64)] * len(self.m.frames)
        complete = np.ones(n, dtype=bool)
        pick[anchor] = np.arange(n)
        anchor_counter = counters[anchor]
        for k in range(anchor):
            pos = pos_by_kind[k]
            j = np.searchsorted(pos, anchor_pos) - 1
            ok = j >= 0
            jj = np.where(ok, j, 0)
            if len(pos):
                ok &= pos[jj] > prev_anchor
                ok &= counters[k][jj] == anchor_counter
            else:
                ok &= False
            complete &= ok
            pick[k] = jj
        values: dict[str, np.ndarray] = {}
        for key, k, sig in self._fields:
            if len(pos_by_kind[k]) == 0:
                values[key] = np.zeros(n)
                continue
            raw_frames = None
            if sig.byte_order != "little_endian":
                raw_frames = [data_by_kind[k][i] for i in pick[k]]
            values[key] = extract_signal(sig, words_by_kind[k][pick[k]], raw_frames, frames[k])
        acc_s, acc_o = self.m.units["accel"]
        gyr_s, gyr_o = self.m.units["gyro"]
        t_s, t_o = self.m.units["timestamp"]
        accel = np.column_stack([values[f"accel{i}"] for i in range(3)]) * acc_s + acc_o
        gyro = np.column_stack([values[f"gyro{i}"] for i in range(3)]) * gyr_s + gyr_o
        ts = np.rint(values["time"] * t_s + t_o).astype(np.int64)
        temp = None
        if "temp" in values:
            tmp_s, tmp_o = self.m.units["temperature"]
            temp = values["temp"] * tmp_s + tmp_o
        finite = np.isfinite(accel).all(axis=1) & np.isfinite(gyro).all(axis=1)
        complete &= finite
        return DbcSamples(
            ts[complete],
            anchor_counter[complete],
            accel[complete],
            gyro[complete],
            None if temp is None else temp[complete],
        )


def _empty(with_temp: bool) -> DbcSamples:
    z = np.empty((0, 3))
    return DbcSamples(
        np.empty(0, np.int64),
        np.empty(0, np.int64),
        z,
        z.copy(),
        np.empty(0) if with_temp else None,
    )


# ------------------------------------------------------------------- encoding
def encode_sample_frames(
    mapping: DbcMapping,
    timestamp_us: np.ndarray,
    counter: np.ndarray,
    accel: np.ndarray,
    gyro: np.ndarray,
    temp: np.ndarray | None,
) -> list[tuple[int, bytes]]:
    """(frame id, data) of n samples in sending order (the simulated IMU's side).

    Inputs in SI (m/s², rad/s, °C) and integer µs; values are saturated to each
    signal's DBC range.
    """
    acc_s, acc_o = mapping.units["accel"]
    gyr_s, gyr_o = mapping.units["gyro"]
    t_s, t_o = mapping.units["timestamp"]
    values: dict[str, np.ndarray] = {}
    for axis in range(3):
        values[mapping.accel[axis]] = (accel[:, axis] - acc_o) / acc_s
        values[mapping.gyro[axis]] = (gyro[:, axis] - gyr_o) / gyr_s
    values[mapping.timestamp] = ((np.asarray(timestamp_us, np.int64) - t_o) / t_s) % (
        1 << mapping.timestamp_bits
    )
    if mapping.temperature and temp is not None:
        tmp_s, tmp_o = mapping.units["temperature"]
        values[mapping.temperature] = (temp - tmp_o) / tmp_s
    for name in mapping.counters:
        values[name] = np.asarray(counter) % mapping.counter_modulo
    per_frame = []
    for msg in mapping.frames:
        words = np.zeros(len(timestamp_us), dtype=np.uint64)
        for sig in msg.signals:
            if sig.name not in values:
                continue
            raw = values[sig.name] / float(sig.scale) - float(sig.offset) / float(sig.scale)
            lo = sig.minimum if sig.minimum is not None else -np.inf
            hi = sig.maximum if sig.maximum is not None else np.inf
            raw = np.clip(raw, (lo - sig.offset) / sig.scale, (hi - sig.offset) / sig.scale)
            length = int(sig.length)
            if sig.byte_order != "little_endian":
                raise MappingError(f"encoding big-endian signal {sig.name} is not supported")
            if sig.is_float:
                bits = np.asarray(raw, np.float32).view(np.uint32).astype(np.uint64)
            else:
                ival = np.rint(raw).astype(np.int64)
                bits = (ival & ((1 << length) - 1)).astype(np.uint64)
            words |= bits << np.uint64(sig.start)
        per_frame.append((msg.frame_id, words.astype("<u8").tobytes(), msg.length))
    out: list[tuple[int, bytes]] = []
    n = len(timestamp_us)
    for i in range(n):  # interleave frames of each sample in sending order
        for frame_id, raw, length in per_frame:
            out.append((frame_id, raw[8 * i : 8 * i + length]))
    return out
