"""What the station offers: device profiles (configs/devices), discovered ports, pose plans.

Uses the shared loaders where they exist (``station.profiles``,
``drivers.discovery``, ``station.sessions.plans``) and reads the TOML files
itself otherwise, so the API answers even while those parts are missing.
"""

from __future__ import annotations

import importlib
import logging
import tomllib
from pathlib import Path
from typing import Any

log = logging.getLogger("station.api")


def _optional(module: str) -> Any | None:
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name and module.startswith(exc.name):
            return None
        raise


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    return str(value)


def _as_dict(obj: Any, name: str) -> dict[str, Any]:
    if isinstance(obj, dict):
        data = dict(obj)
    elif hasattr(obj, "as_dict"):
        data = obj.as_dict()
    elif hasattr(obj, "__dataclass_fields__"):
        data = {k: getattr(obj, k) for k in obj.__dataclass_fields__}
    else:
        data = dict(vars(obj))
    data.setdefault("name", name)
    return _plain(data)


def load_device_profiles(devices_dir: Path) -> dict[str, dict[str, Any]]:
    """Profiles by name: at least ``name``, ``device``, ``description``, ``plan``."""
    profiles_mod = _optional("station.profiles")
    if profiles_mod is not None and hasattr(profiles_mod, "load_profiles"):
        try:
            loaded = profiles_mod.load_profiles(devices_dir)
            out = {name: _as_dict(p, name) for name, p in loaded.items()}
            for profile in out.values():
                profile.pop("path", None)  # the station's file layout is nobody's business
            return out
        except Exception as exc:  # fall back to reading the files: the list must answer
            log.warning("station.profiles failed (%s); reading %s directly", exc, devices_dir)
    out: dict[str, dict[str, Any]] = {}
    for path in sorted(devices_dir.glob("*.toml")) if devices_dir.is_dir() else []:
        try:
            data = tomllib.loads(path.read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            log.warning("skipping device profile %s: %s", path, exc)
            continue
        name = str(data.get("name") or path.stem)
        if not isinstance(data.get("device"), str):
            log.warning("skipping device profile %s: no device string", path)
            continue
        out[name] = _plain({"description": "", "plan": None, **data, "name": name})
    return out


def discover_ports() -> list[dict[str, Any]]:
    """Ports a device may sit on (serial ports, simulated defaults), as device strings."""
    discovery = _optional("drivers.discovery")
    if discovery is not None:
        fn = next(
            (
                getattr(discovery, n)
                for n in ("discover", "discover_devices", "list_ports")
                if hasattr(discovery, n)
            ),
            None,
        )
        if fn is not None:
            try:
                return [_port_dict(p) for p in fn()]
            except Exception as exc:
                log.warning("device discovery failed: %s", exc)
    ports: list[dict[str, Any]] = [{"device": "sim:", "description": "the embedded simulated IMU"}]
    try:
        from serial.tools import list_ports

        for port in list_ports.comports():
            ports.append(
                {"device": f"serial:{port.device}", "description": port.description or port.device}
            )
    except Exception as exc:  # no serial support here: the simulated device is still offered
        log.debug("serial port listing failed: %s", exc)
    return ports


def _port_dict(port: Any) -> dict[str, Any]:
    if isinstance(port, str):
        return {"device": port, "description": ""}
    data = _as_dict(port, "")
    if not data.get("name"):
        data.pop("name", None)
    device = data.get("device") or data.get("device_string") or data.get("string") or ""
    return {**data, "device": str(device), "description": str(data.get("description", ""))}


def load_plans(plans_dir: Path) -> list[dict[str, Any]]:
    plans_mod = _optional("station.sessions.plans")
    if plans_mod is not None and hasattr(plans_mod, "list_plans"):
        try:
            return [_as_dict(p, name) for name, p in plans_mod.list_plans(plans_dir).items()]
        except Exception as exc:
            log.warning("station.sessions.plans failed (%s); reading %s directly", exc, plans_dir)
    out = []
    for path in sorted(plans_dir.glob("*.toml")) if plans_dir.is_dir() else []:
        try:
            data = tomllib.loads(path.read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            log.warning("skipping plan %s: %s", path, exc)
            continue
        out.append(_plain({"description": "", **data, "name": str(data.get("name") or path.stem)}))
    return out
