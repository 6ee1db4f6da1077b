"""Device profiles (``configs/devices/NAME.toml``, docs/contracts.md section 4).

``load_profiles(dir)`` reads them all; ``resolve_device(text)`` turns a profile
NAME or a device string into a device string, so every command and the API
accept either (DESIGN section 8).
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from station.calibration.engine import GYRO_BIAS_OPTIONS
from station.errors import InputError
from station.stored_projection import STORED_VALUES_OPTIONS

_ROOT = Path(__file__).resolve().parents[1]


class ProfileError(InputError):
    code = "bad_profile"


@dataclass
class Profile:
    """One device profile. ``extra`` holds keys this loader does not know."""

    name: str
    device: str
    description: str = ""
    plan: str | None = None
    rate_hz: float | None = None
    limits: dict[str, float] = field(default_factory=dict)
    #: the engine's gyro-bias model for this device (FitOptions.gyro_bias); None: pooled
    gyro_bias: str | None = None
    #: how the values written to a device storing a nested model are obtained
    #: (station.stored_projection: "projection" | "refit"); None: projection
    stored_values: str | None = None
    path: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def default_devices_dir() -> Path:
    """``$STATION_CONFIGS_DIR/devices``, else ``./configs/devices``, else the repo's."""
    env = os.environ.get("STATION_CONFIGS_DIR")
    if env:
        return Path(env) / "devices"
    here = Path.cwd() / "configs" / "devices"
    return here if here.is_dir() else _ROOT / "configs" / "devices"


def load_profile(path: str | os.PathLike[str]) -> Profile:
    """One profile file. Raises ProfileError with the file and the problem."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ProfileError(f"cannot read device profile {path}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ProfileError(f"device profile {path} is not valid TOML: {exc}") from None
    device = data.pop("device", None)
    if not isinstance(device, str) or not device.strip():
        raise ProfileError(
            f"device profile {path} has no device string",
            hint='add e.g. device = "sim:?seed=1"',
        )
    name = str(data.pop("name", path.stem))
    rate = data.pop("rate_hz", None)
    limits = data.pop("limits", {}) or {}
    if rate is not None and not isinstance(rate, (int, float)):
        raise ProfileError(f"device profile {path}: rate_hz must be a number, not {rate!r}")
    if not isinstance(limits, dict):
        raise ProfileError(f"device profile {path}: [limits] must be a table")
    gyro_bias = data.pop("gyro_bias", None)
    if gyro_bias is not None and gyro_bias not in GYRO_BIAS_OPTIONS:
        raise ProfileError(
            f"device profile {path}: gyro_bias must be one of {', '.join(GYRO_BIAS_OPTIONS)}, "
            f"not {gyro_bias!r}"
        )
    stored_values = data.pop("stored_values", None)
    if stored_values is not None and stored_values not in STORED_VALUES_OPTIONS:
        raise ProfileError(
            f"device profile {path}: stored_values must be one of "
            f"{', '.join(STORED_VALUES_OPTIONS)}, not {stored_values!r}"
        )
    return Profile(
        name=name,
        device=device.strip(),
        description=str(data.pop("description", "")),
        plan=data.pop("plan", None),
        rate_hz=float(rate) if rate is not None else None,
        limits={str(k): float(v) for k, v in limits.items()},
        gyro_bias=gyro_bias,
        stored_values=stored_values,
        path=str(path),
        extra=data,
    )


def load_profiles(directory: str | os.PathLike[str] | None = None) -> dict[str, Profile]:
    """All profiles in ``directory`` (default :func:`default_devices_dir`) by name."""
    directory = Path(directory) if directory is not None else default_devices_dir()
    if not directory.is_dir():
        return {}
    profiles: dict[str, Profile] = {}
    for path in sorted(directory.glob("*.toml")):
        profile = load_profile(path)
        profiles[profile.name] = profile
    return profiles


def is_device_string(text: str) -> bool:
    from drivers.device_string import KNOWN_SCHEMES

    scheme, sep, _ = text.strip().partition(":")
    return bool(sep) and scheme in KNOWN_SCHEMES


def resolve_device(name_or_string: str, directory: str | os.PathLike[str] | None = None) -> str:
    """A device string as given, or the ``device`` of the profile of that name."""
    text = (name_or_string or "").strip()
    if is_device_string(text):
        return text
    directory = Path(directory) if directory is not None else default_devices_dir()
    path = directory / f"{text}.toml"
    if text and "/" not in text and path.is_file():
        return load_profile(path).device
    profiles = load_profiles(directory) if text else {}
    if text in profiles:
        return profiles[text].device
    known = ", ".join(sorted(profiles)) or "none"
    raise ProfileError(
        f"{text!r} is neither a device string nor a device profile",
        hint=f"use e.g. sim: or serial:/dev/ttyUSB0?format=csv, or a profile ({known})",
    )
