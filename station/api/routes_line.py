"""The line dashboard's JSON (``/api/line/...``) and its page (``/line``).

Every query reads the station's database; on a shared PostgreSQL database that
is every station of the line (``station`` filters one). Product limits come
from ``configs/products`` so distributions and control charts can be drawn
against the spec.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path as FsPath
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Query
from fastapi.responses import FileResponse, HTMLResponse, Response

from station.api.errors import responses
from station.api.services import Services, get_services
from station.products import ProductError, check_name, load_products
from station.storage import Store
from station.storage.line import (
    LineFilter,
    control_chart,
    distribution,
    line_summary,
    line_yield,
    products_seen,
)
from station.storage.values import VALUE_KEYS, unit_of

router = APIRouter()
Svc = Annotated[Services, Depends(get_services)]
Days = Annotated[float, Query(gt=0, le=3660, description="the last N days")]
Product = Annotated[str | None, Query(max_length=100)]
Station = Annotated[str | None, Query(max_length=200)]
Outcome = Annotated[Literal["verified", "written", "rolled_back", "not_written"] | None, Query()]
#: every value key as an enum in the OpenAPI schema (clients and fuzzers see the valid ones)
KeyName = Literal[VALUE_KEYS]  # type: ignore[valid-type]
Key = Annotated[KeyName, Query(description="e.g. accelerometer.scale.s_x")]
BY_PATTERN = r"^(day|product|station)(,(day|product|station)){0,2}$"


async def _line_filter(
    days: Days = 30, product: Product = None, station: Station = None
) -> LineFilter:
    """The query parameters every line query takes (async: no threadpool for a dataclass)."""
    return LineFilter(days=days, product=product or None, station=station or None)


async def _outcome_filter(
    flt: Annotated[LineFilter, Depends(_line_filter)], outcome: Outcome = None
) -> LineFilter:
    """The same, and the calibrations' outcome (the per-parameter queries take it)."""
    return replace(flt, outcome=outcome)


#: ``days``, ``product``, ``station`` as a LineFilter
Filter = Annotated[LineFilter, Depends(_line_filter)]
#: the same and ``outcome``
OutcomeFilter = Annotated[LineFilter, Depends(_outcome_filter)]


def _products(svc: Services) -> dict[str, Any]:
    try:
        return load_products(svc.settings.configs_dir / "products")
    except ProductError:
        return {}


def _spec(
    svc: Services, key: str, product: str | None, products_seen: list[str]
) -> dict[str, Any] | None:
    """The product's limit on ``key`` (the filter's product, else the only one seen)."""
    name = product or (products_seen[0] if len(products_seen) == 1 else None)
    prod = _products(svc).get(name) if name else None
    lim = prod.limit_of(key) if prod is not None else None
    if lim is None:
        return None
    return {"product": name, "low": lim.low, "high": lim.high}


def _described(
    svc: Services, store: Store, key: str, flt: LineFilter, out: dict[str, Any]
) -> dict[str, Any]:
    """A chart of parameter ``key`` with its name, unit and the product's limit on it."""
    out["name"], out["unit"] = check_name(key, "parameter"), unit_of(key)
    seen = products_seen(store, flt) if not flt.product else [flt.product]
    out["spec"] = _spec(svc, key, flt.product, seen)
    return out


@router.get("/api/line/summary", tags=["line"], summary="products, stations and keys on the line")
def summary(svc: Svc, flt: Filter) -> dict[str, Any]:
    out = line_summary(svc.require_store(), flt)
    out["names"] = {k: check_name(k, "parameter") for k in out["keys"]}
    out["spec_products"] = sorted(_products(svc))
    return out


@router.get(
    "/api/line/yield",
    tags=["line"],
    responses=responses(422),
    summary="yield by day, product and/or station",
)
def yield_(
    svc: Svc,
    flt: Filter,
    by: Annotated[
        str, Query(pattern=BY_PATTERN, description="comma list of day, product, station")
    ] = "day",
    units: Annotated[
        bool, Query(description="also count distinct serials (scans every row)")
    ] = False,
) -> dict[str, Any]:
    """yield = calibrations verified on the device AND passing the spec / all calibrations
    (whole UTC days)."""
    dims = list(dict.fromkeys(d.strip() for d in by.split(",") if d.strip()))
    rows = line_yield(svc.require_store(), dims, flt, units=units)
    return {"by": dims, "rows": rows}


@router.get(
    "/api/line/distribution",
    tags=["line"],
    responses=responses(422),
    summary="distribution of one parameter across units, with the spec limits",
)
def dist(
    svc: Svc,
    key: Key,
    flt: OutcomeFilter,
    bins: Annotated[int, Query(ge=1, le=500)] = 30,
) -> dict[str, Any]:
    store = svc.require_store()
    return _described(svc, store, key, flt, distribution(store, key, flt, bins))


@router.get(
    "/api/line/control",
    tags=["line"],
    responses=responses(422),
    summary="control chart (x̄, 3σ limits, drift) of one parameter",
)
def control(
    svc: Svc,
    key: Key,
    flt: OutcomeFilter,
    by: Literal["day", "station", "product"] = "day",
) -> dict[str, Any]:
    store = svc.require_store()
    return _described(svc, store, key, flt, control_chart(store, key, flt, by))


@router.get("/line", include_in_schema=False)
def page(svc: Svc) -> Response:
    index = FsPath(svc.settings.web_dir) / "line.html"
    if index.is_file():
        return FileResponse(index, media_type="text/html; charset=utf-8")
    return HTMLResponse("<!doctype html><title>Line</title><p>web/line.html is not installed.</p>")
