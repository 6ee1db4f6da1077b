"""Product specs (DESIGN section 11): what every unit of a product must meet.

``configs/products/NAME.toml``::

    name = "sim-imu"
    description = "..."
    plan = "default"                       # the pose plan to run, and/or
    [target]                               # the 1σ a session aims for (key → max)
    "accelerometer.std.scale" = 5e-4
    [match]                                # which devices are this product when nobody says
    kinds = ["sim"]                        # DeviceInfo.kind of the driver
    [limits.parameters]                    # each parameter: [low, high], or a number x = [-x, x]
    "accelerometer.scale" = [0.9, 1.1]     # a group key applies to each of its axes
    "accelerometer.scale.s_z" = [0.95, 1.05]   # a single axis wins over its group
    [limits.std]                           # 1σ of the fit: a number = max
    "accelerometer.scale" = 1e-3           # (the ".std." may be left out here)
    [limits.residuals]
    "accelerometer.residual_rms" = 0.03    # m/s²;  gyroscope: rad
    [limits.agreement]                     # between the IMUs of one board: max |difference|
    "accelerometer.scale" = 0.01
    [thermal]                              # the part's random walk, raw units/√s: a
    drift_walk = { accelerometer = 2e-5, gyroscope = 2e-6 }   # drift the thermal fit assumes at least

Keys are ``station.storage.values`` keys (DESIGN section 2's names).

``evaluate(product, records)`` → the checks, one per limit and IMU (each
``{"name", "key", "value", "low", "high", "unit", "pass", "kind", "imu"}``, plus
``held`` and ``message`` on a parameter the fit held: a limit on a held
parameter's 1σ fails, "held, not measured") plus the agreement checks; ``verdict(product, records)`` wraps them with the
overall ``pass``. The verdict depends only on the records' numbers and the
product — never on how the device was named — and ``resolve_product`` picks
the product the same way for a profile name, a device string or a fixture
slot: the name asked for, else the profile's ``product``, else the one product
whose ``[match]`` takes the device's kind.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from station.errors import InputError
from station.storage.values import (
    GROUPS,
    PARAMETER_KEYS,
    RESIDUAL_KEYS,
    STD_KEYS,
    record_values,
    unit_of,
)

_ROOT = Path(__file__).resolve().parents[1]

#: relative tolerance on a limit: a value equal to it up to the last bits passes on
#: every machine (another BLAS must not flip a verdict)
LIMIT_RTOL = 1e-9

KINDS = ("parameter", "std", "residual", "agreement")


class ProductError(InputError):
    """A product spec that cannot be used as written (file, key or limit)."""

    code = "bad_product"


class UnknownProduct(ProductError):
    code = "unknown_product"


@dataclass(frozen=True)
class Limit:
    """One bound: ``low <= value <= high`` (None = unbounded on that side)."""

    key: str
    kind: str
    low: float | None
    high: float | None

    @property
    def unit(self) -> str:
        return unit_of(self.key)

    @property
    def name(self) -> str:
        return check_name(self.key, self.kind)


@dataclass(frozen=True)
class Product:
    name: str
    description: str = ""
    plan: str | None = None
    #: key → max 1σ a session aims for
    target_uncertainty: dict[str, float] = field(default_factory=dict)
    limits: tuple[Limit, ...] = ()
    agreement: tuple[Limit, ...] = ()
    match_kinds: tuple[str, ...] = ()
    path: str = ""
    #: the part's random-walk intensity per sensor, raw units/√s (its Allan deviation
    #: spec): the thermal fit's floor on the drift it assumes (ThermalOptions.drift_walk)
    thermal_drift_walk: dict[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "description": self.description,
            "plan": self.plan,
            "target_uncertainty": dict(self.target_uncertainty),
            "limits": [_limit_dict(x) for x in self.limits],
            "agreement": [_limit_dict(x) for x in self.agreement],
            "match": {"kinds": list(self.match_kinds)},
            "thermal": {"drift_walk": dict(self.thermal_drift_walk)},
            "path": self.path,
        }

    def limit_of(self, key: str) -> Limit | None:
        """The parameter/std/residual limit on ``key`` (None when the spec has none)."""
        for lim in self.limits:
            if lim.key == key:
                return lim
        return None


def _limit_dict(x: Limit) -> dict[str, Any]:
    return {
        "key": x.key,
        "kind": x.kind,
        "name": x.name,
        "low": x.low,
        "high": x.high,
        "unit": x.unit,
    }


def check_name(key: str, kind: str) -> str:
    """A human name: ``accelerometer.std.scale.s_x`` → ``1σ of accelerometer scale s_x``."""
    parts = key.split(".")
    if parts[-1] == "residual_rms":
        return f"{parts[0]} residual RMS"
    text = f"1σ of {parts[0]} {parts[2]} {parts[3]}" if parts[1] == "std" else " ".join(parts)
    return f"IMU agreement: {text}" if kind == "agreement" else text


# ----------------------------------------------------------------- loading
def default_products_dir() -> Path:
    """``$STATION_CONFIGS_DIR/products``, else ``./configs/products``, else the repo's."""
    env = os.environ.get("STATION_CONFIGS_DIR")
    if env:
        return Path(env) / "products"
    here = Path.cwd() / "configs" / "products"
    return here if here.is_dir() else _ROOT / "configs" / "products"


def _expand(key: str, kind: str, where: str) -> list[str]:
    """A key or group key → the full keys it covers, for one kind of limit."""
    parts = key.split(".")
    if kind == "std" and len(parts) >= 2 and parts[1] != "std":
        parts.insert(1, "std")  # "accelerometer.scale" under [limits.std]
    full = ".".join(parts)
    pool = {
        "parameter": PARAMETER_KEYS,
        "agreement": PARAMETER_KEYS,
        "std": STD_KEYS,
        "residual": RESIDUAL_KEYS,
    }[kind]
    if full in pool:
        return [full]
    covered = [k for k in pool if k.startswith(full + ".")]
    if not covered:
        groups = ", ".join(f"{s}.{g}" for s, gs in GROUPS.items() for g, _ in gs)
        raise ProductError(
            f"{where}: unknown key {key!r}",
            hint=f"a parameter like accelerometer.scale.s_x or a group ({groups}); "
            "residuals: accelerometer.residual_rms, gyroscope.residual_rms",
        )
    return covered


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ProductError(f"{where}: {value!r} is not a finite number")
    return float(value)


def _bounds(value: Any, kind: str, where: str) -> tuple[float | None, float | None]:
    if isinstance(value, (list, tuple)):
        if len(value) != 2:
            raise ProductError(f"{where}: a range is [low, high], got {len(value)} numbers")
        low, high = (_number(v, where) for v in value)
    elif isinstance(value, Mapping):
        extra = set(value) - {"min", "max"}
        if extra or not value:
            raise ProductError(f"{where}: a limit table holds min and/or max only")
        low = _number(value["min"], where) if "min" in value else None
        high = _number(value["max"], where) if "max" in value else None
    else:
        x = _number(value, where)
        if kind == "parameter":
            if x <= 0:
                raise ProductError(f"{where}: a single number means ±x and must be > 0")
            low, high = -x, x
        else:
            low, high = (0.0 if x >= 0 else None), x
    if low is not None and high is not None and low > high:
        raise ProductError(f"{where}: low {low} is above high {high}")
    if kind in ("std", "residual", "agreement") and high is not None and high < 0:
        raise ProductError(f"{where}: a {kind} limit cannot be negative")
    return low, high


def _limits(table: Any, kind: str, where: str) -> tuple[Limit, ...]:
    if table is None:
        return ()
    if not isinstance(table, Mapping):
        raise ProductError(f"{where} must be a table of key = limit")
    # group keys first, then single axes, so an axis overrides its group
    out: dict[str, Limit] = {}
    for key in sorted(table, key=lambda k: -len(_expand(k, kind, where))):
        low, high = _bounds(table[key], kind, f"{where}.{key}")
        for full in _expand(key, kind, where):
            out[full] = Limit(full, kind, low, high)
    order = {k: i for i, k in enumerate(PARAMETER_KEYS + STD_KEYS + RESIDUAL_KEYS)}
    return tuple(sorted(out.values(), key=lambda x: order[x.key]))


def parse_product(data: Mapping[str, Any], *, source: str = "", name: str | None = None) -> Product:
    """Validate a product table (as read from TOML). Raises ProductError."""
    where = source or "product"
    known = {"name", "description", "plan", "target", "match", "limits", "thermal"}
    unknown = set(data) - known
    if unknown:
        raise ProductError(
            f"{where}: unknown key(s) {', '.join(sorted(unknown))}",
            hint=f"a product has {', '.join(sorted(known))}",
        )
    pname = data.get("name", name)
    if not isinstance(pname, str) or not pname.strip():
        raise ProductError(f"{where}: a product needs a name")
    plan = data.get("plan")
    if plan is not None and not isinstance(plan, str):
        raise ProductError(f"{where}: plan must be a pose plan name")
    target_raw = data.get("target") or {}
    if not isinstance(target_raw, Mapping):
        raise ProductError(f"{where}: [target] must be a table of key = max 1σ")
    target: dict[str, float] = {}
    for key, value in target_raw.items():
        x = _number(value, f"{where}.target.{key}")
        if x <= 0:
            raise ProductError(f"{where}.target.{key}: a target 1σ must be > 0")
        for full in _expand(key, "std", f"{where}.target"):
            target[full] = x
    if plan is None and not target:
        raise ProductError(
            f"{where}: say how to calibrate a unit",
            hint='give plan = "NAME" (configs/plans) or a [target] of 1σ values',
        )
    limits_raw = data.get("limits") or {}
    if not isinstance(limits_raw, Mapping):
        raise ProductError(f"{where}: [limits] must be a table")
    bad = set(limits_raw) - {"parameters", "std", "residuals", "agreement"}
    if bad:
        raise ProductError(
            f"{where}: unknown limit table(s) {', '.join(sorted(bad))}",
            hint="limits.parameters, limits.std, limits.residuals, limits.agreement",
        )
    limits = (
        _limits(limits_raw.get("parameters"), "parameter", f"{where}: limits.parameters")
        + _limits(limits_raw.get("std"), "std", f"{where}: limits.std")
        + _limits(limits_raw.get("residuals"), "residual", f"{where}: limits.residuals")
    )
    agreement = _limits(limits_raw.get("agreement"), "agreement", f"{where}: limits.agreement")
    match = data.get("match") or {}
    kinds = match.get("kinds", []) if isinstance(match, Mapping) else None
    if not isinstance(kinds, list) or not all(isinstance(k, str) for k in kinds):
        raise ProductError(f"{where}: match.kinds must be a list of device kinds")
    thermal = _thermal(data.get("thermal"), where)
    return Product(
        name=pname.strip(),
        description=str(data.get("description") or ""),
        plan=plan,
        target_uncertainty=target,
        limits=limits,
        agreement=agreement,
        match_kinds=tuple(kinds),
        path=source,
        thermal_drift_walk=thermal,
    )


def _thermal(table: Any, where: str) -> dict[str, float]:
    """``[thermal] drift_walk = {accelerometer = x, gyroscope = y}`` (raw units/√s)."""
    if table is None:
        return {}
    if not isinstance(table, Mapping) or set(table) - {"drift_walk"}:
        raise ProductError(
            f"{where}: [thermal] holds drift_walk only",
            hint="drift_walk = { accelerometer = 2e-5, gyroscope = 2e-6 }  # units/√s",
        )
    walk = table.get("drift_walk") or {}
    if not isinstance(walk, Mapping) or set(walk) - {"accelerometer", "gyroscope"}:
        raise ProductError(
            f"{where}: thermal.drift_walk is a table of accelerometer and/or gyroscope",
            hint="raw units/√s: m/s²/√s and rad/s/√s",
        )
    out = {}
    for sensor, value in walk.items():
        x = _number(value, f"{where}: thermal.drift_walk.{sensor}")
        if x < 0:
            raise ProductError(f"{where}: thermal.drift_walk.{sensor} must be >= 0")
        out[sensor] = x
    return out


def load_product_file(path: str | os.PathLike[str]) -> Product:
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ProductError(f"cannot read product spec {path}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ProductError(f"product spec {path} is not valid TOML: {exc}") from None
    product = parse_product(data, source=str(path), name=path.stem)
    if product.name != path.stem:
        raise ProductError(
            f"product spec {path} names itself {product.name!r}",
            hint=f"the name must be the file's: {path.stem!r}",
        )
    return product


def load_products(directory: str | os.PathLike[str] | None = None) -> dict[str, Product]:
    """Every ``*.toml`` of the folder, by name (a missing folder: none)."""
    folder = Path(directory) if directory is not None else default_products_dir()
    if not folder.is_dir():
        return {}
    return {p.stem: load_product_file(p) for p in sorted(folder.glob("*.toml"))}


def load_product(name: str, directory: str | os.PathLike[str] | None = None) -> Product:
    products = load_products(directory)
    if name not in products:
        raise UnknownProduct(
            f"no product {name!r}",
            hint=f"known: {', '.join(sorted(products)) or 'none'} (configs/products/NAME.toml)",
        )
    return products[name]


def resolve_product(
    requested: str | None,
    products: Mapping[str, Product],
    *,
    profile_product: str | None = None,
    device_kind: str | None = None,
) -> Product | None:
    """The product of a session: the one asked for, else the device profile's, else
    the single product whose ``[match] kinds`` holds the device's kind (the driver's
    ``DeviceInfo.kind``, the same however the device was named); None when none fits.
    Several matching products without a name asked for is an error (no silent pick)."""
    for name in (requested, profile_product):
        if name:
            if name not in products:
                raise UnknownProduct(
                    f"no product {name!r}",
                    hint=f"known: {', '.join(sorted(products)) or 'none'}",
                )
            return products[name]
    if device_kind:
        hits = sorted(n for n, p in products.items() if device_kind in p.match_kinds)
        if len(hits) > 1:
            raise ProductError(
                f"products {', '.join(hits)} all match devices of kind {device_kind!r}",
                hint='name the product in the request ("product": "...") or the device profile',
            )
        if hits:
            return products[hits[0]]
    return None


# -------------------------------------------------------------- evaluation
def _passes(value: float | None, low: float | None, high: float | None) -> bool:
    if value is None:
        return False
    if low is not None and value < low - LIMIT_RTOL * max(1.0, abs(low)):
        return False
    return not (high is not None and value > high + LIMIT_RTOL * max(1.0, abs(high)))


def _instance(record: Mapping[str, Any], index: int) -> int:
    sensor = record.get("sensor") if isinstance(record.get("sensor"), Mapping) else {}
    instance = sensor.get("instance")
    return instance if isinstance(instance, int) and not isinstance(instance, bool) else index


def evaluate(
    product: Product, records: Mapping[str, Any] | Sequence[Mapping[str, Any]]
) -> list[dict[str, Any]]:
    """Every check of ``product`` on one record or on the records of one board's IMUs.

    One check per limit and IMU (``imu`` = the record's ``sensor.instance``, or its
    position), then one per agreement limit across the IMUs (value = max − min of
    the key over them; only with two IMUs or more). A value the record lacks fails
    its check (``value`` None, ``message`` says why).
    """
    recs = [records] if isinstance(records, Mapping) else list(records)
    if not recs:
        raise ProductError("no calibration record to evaluate")
    checks: list[dict[str, Any]] = []
    values = [record_values(r) for r in recs]
    imus = [_instance(r, i) for i, r in enumerate(recs)]
    several = len(recs) > 1
    for vals, imu in zip(values, imus, strict=True):
        for lim in product.limits:
            value = vals.get(lim.key)
            check = {
                "name": lim.name if not several else f"IMU {imu}: {lim.name}",
                "key": lim.key,
                "kind": lim.kind,
                "imu": imu,
                "value": value,
                "low": lim.low,
                "high": lim.high,
                "unit": lim.unit,
                "pass": _passes(value, lim.low, lim.high),
            }
            why = held_parameter(recs[imus.index(imu)], lim.key)
            if why is not None:
                _mark_held(check, lim, why)
            elif value is None:
                check["message"] = "the record holds no value for this check"
            elif lim.key == "gyroscope.residual_rms" and gyro_scale_held(recs[imus.index(imu)]):
                # no gyro scale was fitted: the residual is the sensor's own scale error
                # over the turns, not a measure of the fit (the bias is from still poses)
                check["pass"], check["applies"] = True, False
                check["message"] = (
                    "not checked: the motions do not determine the gyroscope scale (held at "
                    "nominal, model bias), so the residual shows the sensor's scale error"
                )
            checks.append(check)
    if several:
        for lim in product.agreement:
            got = [v.get(lim.key) for v in values]
            value = None if any(g is None for g in got) else max(got) - min(got)  # type: ignore[type-var,operator]
            check = {
                "name": lim.name,
                "key": lim.key,
                "kind": "agreement",
                "imu": None,
                "value": value,
                "low": lim.low,
                "high": lim.high,
                "unit": lim.unit,
                "pass": _passes(value, lim.low, lim.high),
            }
            if value is None:
                check["message"] = "an IMU's record holds no value for this check"
            checks.append(check)
    return checks


def held_parameter(record: Mapping[str, Any], key: str) -> str | None:
    """Why the fit held the parameter of ``key`` (a parameter or its 1σ), or None when it
    was fitted. From the sensor's ``held`` markers (docs/contracts.md, "Held parameters");
    a record written before them (1σ 0) from ``model_used.held``."""
    parts = key.split(".")
    if len(parts) != 4 and not (len(parts) == 3 and parts[1] != "std"):
        return None  # a residual
    sensor, group, name = (parts[0], parts[2], parts[3]) if parts[1] == "std" else parts
    section = record.get(sensor) if isinstance(record.get(sensor), Mapping) else {}
    marks = section.get("held") if isinstance(section.get("held"), Mapping) else None
    if marks is not None:
        entry = (
            (marks.get(group) or {}).get(name) if isinstance(marks.get(group), Mapping) else None
        )
        return None if entry is None else str(entry.get("why") or "not fitted")
    used = record.get("model_used") if isinstance(record.get("model_used"), Mapping) else {}
    for h in used.get("held") or []:
        if (
            isinstance(h, Mapping)
            and h.get("sensor") == sensor
            and h.get("group") == group
            and name in (h.get("parameters") or [])
        ):
            return str(h.get("why") or "not fitted")
    return None


def _mark_held(check: dict[str, Any], lim: Limit, why: str) -> None:
    """A check on a parameter the fit held (not measured). A limit on its 1σ fails: the
    spec asks for the parameter to be measured that well, and it was not measured at
    all (a null 1σ is no evidence of a small one). A limit on its value is checked on
    the value held (what the device applies) and says it was not measured."""
    check["held"] = True
    if lim.kind == "std":
        check["value"], check["pass"] = None, False
        check["message"] = (
            f"held, not measured ({why}): the spec's limit on its 1σ cannot be met by a "
            "fit that did not measure it"
        )
    else:
        check["message"] = (
            f"held, not measured ({why}): checked on the value held, not on the unit's own"
        )


def gyro_scale_held(record: Mapping[str, Any]) -> bool:
    """The fit held the gyro scale at nominal because the motions could not determine it
    (``model_used``: gyroscope ``bias`` where more was requested)."""
    used = record.get("model_used") if isinstance(record.get("model_used"), Mapping) else {}
    requested = used.get("requested") if isinstance(used.get("requested"), Mapping) else {}
    return used.get("gyroscope") == "bias" and requested.get("gyroscope") != "bias"


def verdict(
    product: Product, records: Mapping[str, Any] | Sequence[Mapping[str, Any]]
) -> dict[str, Any]:
    """``{"product", "pass", "checks", "failed"}``: what the review shows and stores."""
    checks = evaluate(product, records)
    failed = [c["name"] for c in checks if not c["pass"]]
    return {"product": product.name, "pass": not failed, "checks": checks, "failed": failed}


def product_review(
    records: Mapping[str, Any] | Sequence[Mapping[str, Any]],
    *,
    requested: str | None = None,
    profile_product: str | None = None,
    device_kind: str | None = None,
    products: Mapping[str, Product] | None = None,
    products_dir: str | os.PathLike[str] | None = None,
) -> dict[str, Any] | None:
    """What a session's review shows for its product, in one call: the product
    resolved as :func:`resolve_product` does (so a board gets the same verdict
    however its device was named), then :func:`verdict` on its records (one per
    IMU). None when no product applies. Raises UnknownProduct / ProductError."""
    if products is None:
        products = load_products(products_dir)
    product = resolve_product(
        requested, products, profile_product=profile_product, device_kind=device_kind
    )
    return None if product is None else verdict(product, records)
