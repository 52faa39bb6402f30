"""Real runway geometry (from the LARD runway database) and the geodesy to use it.

Source: ``lard_runways_database.json`` of the LARD project (DEEL, MIT licence; the
notice is kept beside the shipped table in ``LICENSE-LARD.txt``). The package ships a
compact table derived from it, ``runways_lard.json``, made by :func:`derive_table`:
per runway end only the geodetic coordinates of its four corners, already put in
the geometric LARDv2 order ``TR, TL, BL, BR``.

Corner mapping (checked on every entry by :func:`derive_table`, not assumed):
in the database the pair ``{A, B}`` is always the far end and ``{C, D}`` the
threshold of the designated runway end - the azimuth from the midpoint of C, D
to the midpoint of A, B agrees with ``10 * designator`` to within the local
magnetic variation (worst case 21 deg, FMEP). Which corner of a pair is *left*
is **not** consistent in the database (A is the far-left corner in 78 of the 127
kept ends, C the threshold-left one in 46), so left/right is decided geometrically: looking along the approach direction,
the corner with the positive cross product ``axis x (corner - centre)`` (east-north
plane, z up) is on the left. Result: ``TR``/``TL`` = far-right/far-left, ``BL``/``BR`` =
threshold-left/threshold-right as seen by an aircraft approaching that end.

The database's ECEF ``position`` fields lie on a sphere of radius 6371010 m (+
altitude), not on the WGS84 ellipsoid, so they are dropped; the WGS84 geodetic
``coordinate`` fields are kept (LARD's own labelling tool uses those too).

Entries that are not runways are excluded with a recorded reason (see
``EXCLUSION_RULES``): the test entries ``RANG``/``RANG_2`` (20 m squares,
designator ``RH``) and ``FAKE`` (two runways 700 km apart whose headings do not
match their designators).

Local frame: every airport gets an east-north-up (ENU) frame at the geodetic point
of the mean ECEF position of all its runway corners, at their mean altitude. The
synthetic world is the tangent plane ``z = 0`` of that frame: runway corners keep
their true horizontal ENU position and their elevation is dropped. Runway slopes
(up to about 0.3 % in the database) and the earth's curvature (2.8 m at 6 km)
would otherwise make a flat rendered ground disagree with the projected labels by
several pixels at close range.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import UserError
from ..fsutil import load_json

# WGS84 ellipsoid
WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)

#: corner roles in LARDv2 geometric order
CORNER_ROLES = ("TR", "TL", "BL", "BR")

TABLE_PATH = Path(__file__).with_name("runways_lard.json")

_DESIGNATOR_RE = re.compile(r"^(\d{1,2})([LRC]?)$")

#: rules applied by :func:`derive_table`; a runway end failing one is dropped,
#: an airport left without runway ends (or too spread out) is excluded
EXCLUSION_RULES = {
    "designator": "designator must be 1-2 digits 1..36 with an optional L/R/C suffix",
    "length_m": (500.0, 6000.0),
    "width_m": (10.0, 120.0),
    "heading_tolerance_deg": 30.0,  # |true azimuth - 10*designator| (magnetic variation)
    "max_airport_extent_m": 20000.0,
}


# --------------------------------------------------------------------------- geodesy


def geodetic_to_ecef(lat_deg, lon_deg, alt_m) -> np.ndarray:
    """WGS84 geodetic (degrees, degrees, metres above the ellipsoid) -> ECEF metres.

    Inputs broadcast; returns an array of shape ``broadcast_shape + (3,)``.
    """
    lat = np.radians(np.asarray(lat_deg, dtype=np.float64))
    lon = np.radians(np.asarray(lon_deg, dtype=np.float64))
    alt = np.asarray(alt_m, dtype=np.float64)
    s, c = np.sin(lat), np.cos(lat)
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * s * s)
    x = (n + alt) * c * np.cos(lon)
    y = (n + alt) * c * np.sin(lon)
    z = (n * (1.0 - WGS84_E2) + alt) * s
    return np.stack(np.broadcast_arrays(x, y, z), axis=-1)


def ecef_to_geodetic(xyz) -> np.ndarray:
    """ECEF metres ``(..., 3)`` -> WGS84 ``(..., 3)`` = latitude deg, longitude deg, altitude m.

    Iterative (Bowring start, 6 fixed-point steps: sub-millimetre for any point
    within 100 km of the surface).
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    lat = np.arctan2(z, p * (1.0 - WGS84_E2))
    alt = np.zeros_like(p)
    for _ in range(6):
        s = np.sin(lat)
        n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * s * s)
        alt = p / np.cos(lat) - n
        lat = np.arctan2(z, p * (1.0 - WGS84_E2 * n / (n + alt)))
    return np.stack([np.degrees(lat), np.degrees(lon), alt], axis=-1)


def _enu_basis(lat0_deg: float, lon0_deg: float) -> np.ndarray:
    """Rows = east, north, up unit vectors in ECEF at (lat0, lon0); shape (3, 3)."""
    la, lo = math.radians(lat0_deg), math.radians(lon0_deg)
    sl, cl, so, co = math.sin(la), math.cos(la), math.sin(lo), math.cos(lo)
    return np.array(
        [
            [-so, co, 0.0],
            [-sl * co, -sl * so, cl],
            [cl * co, cl * so, sl],
        ]
    )


def ecef_to_enu(xyz, lat0_deg: float, lon0_deg: float, alt0_m: float) -> np.ndarray:
    """ECEF metres ``(..., 3)`` -> local east/north/up metres at the given origin."""
    origin = geodetic_to_ecef(lat0_deg, lon0_deg, alt0_m)
    return (np.asarray(xyz, dtype=np.float64) - origin) @ _enu_basis(lat0_deg, lon0_deg).T


def enu_to_ecef(enu, lat0_deg: float, lon0_deg: float, alt0_m: float) -> np.ndarray:
    """Local east/north/up metres ``(..., 3)`` -> ECEF metres (inverse of :func:`ecef_to_enu`)."""
    origin = geodetic_to_ecef(lat0_deg, lon0_deg, alt0_m)
    return np.asarray(enu, dtype=np.float64) @ _enu_basis(lat0_deg, lon0_deg) + origin


# --------------------------------------------------------------------------- table derivation


def parse_designator(designator: str) -> tuple[int, str] | None:
    """``'09L'`` -> ``(9, 'L')``; ``None`` when it is not a runway designator."""
    m = _DESIGNATOR_RE.match(designator)
    if not m or not 1 <= int(m.group(1)) <= 36:
        return None
    return int(m.group(1)), m.group(2)


def _wrap180(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def _end_geometry(corners_llh: dict[str, list[float]]) -> tuple[np.ndarray, dict[str, float]]:
    """Corners A..D (lat, lon, alt) -> ((4, 3) ENU at their own centroid in A,B,C,D order, stats)."""
    llh = np.array([corners_llh[k] for k in "ABCD"], dtype=np.float64)
    ecef = geodetic_to_ecef(llh[:, 0], llh[:, 1], llh[:, 2])
    c = ecef_to_geodetic(ecef.mean(axis=0))
    enu = ecef_to_enu(ecef, c[0], c[1], c[2])
    far, near = (enu[0] + enu[1]) / 2, (enu[2] + enu[3]) / 2
    axis = far - near
    stats = {
        "azimuth_deg": math.degrees(math.atan2(axis[0], axis[1])) % 360.0,
        "length_m": float(np.hypot(axis[0], axis[1])),
        "width_far_m": float(np.linalg.norm(enu[0, :2] - enu[1, :2])),
        "width_near_m": float(np.linalg.norm(enu[2, :2] - enu[3, :2])),
    }
    return enu, stats


def derive_table(db: dict[str, Any], source_name: str = "lard_runways_database.json") -> dict[str, Any]:
    """Raw LARD runway database (parsed JSON) -> the compact table shipped in the package.

    Output: ``{"source", "license", "corner_order", "exclusion_rules", "excluded":
    {ICAO or ICAO/RWY: reason}, "airports": {ICAO: {RWY: {"TR"|"TL"|"BL"|"BR":
    [lat_deg, lon_deg, alt_m]}}}}`` with coordinates rounded to 1e-9 deg / 1 mm.
    Raises :class:`UserError` naming the entry when the database is malformed.
    """
    rules = EXCLUSION_RULES
    airports: dict[str, dict[str, dict[str, list[float]]]] = {}
    excluded: dict[str, str] = {}
    for icao in sorted(db):
        ends_out: dict[str, dict[str, list[float]]] = {}
        if not isinstance(db[icao], dict):
            raise UserError(f"{source_name}: airport {icao!r}: expected an object of runway ends")
        for rwy in sorted(db[icao]):
            entry = db[icao][rwy]
            where = f"{source_name}: {icao}/{rwy}"
            try:
                llh = {
                    k: [float(entry[k]["coordinate"][f]) for f in ("latitude", "longitude", "altitude")]
                    for k in "ABCD"
                }
            except (KeyError, TypeError, ValueError) as e:
                raise UserError(
                    f"{where}: expected corners A..D each with coordinate.latitude/longitude/altitude ({e!r})"
                ) from None
            parsed = parse_designator(rwy)
            if parsed is None:
                excluded[f"{icao}/{rwy}"] = rules["designator"]
                continue
            enu, st = _end_geometry(llh)
            lo, hi = rules["length_m"]
            if not lo <= st["length_m"] <= hi:
                excluded[f"{icao}/{rwy}"] = f"length {st['length_m']:.0f} m outside [{lo:.0f}, {hi:.0f}]"
                continue
            wlo, whi = rules["width_m"]
            if not (wlo <= st["width_far_m"] <= whi and wlo <= st["width_near_m"] <= whi):
                excluded[f"{icao}/{rwy}"] = (
                    f"width {st['width_near_m']:.1f}/{st['width_far_m']:.1f} m outside [{wlo:.0f}, {whi:.0f}]"
                )
                continue
            dev = _wrap180(st["azimuth_deg"] - 10.0 * parsed[0])
            if abs(dev) > rules["heading_tolerance_deg"]:
                excluded[f"{icao}/{rwy}"] = (
                    f"threshold->far-end azimuth {st['azimuth_deg']:.1f} deg is {dev:+.1f} deg from "
                    f"designator heading {10 * parsed[0]} deg"
                )
                continue
            far_c, near_c = (enu[0] + enu[1]) / 2, (enu[2] + enu[3]) / 2
            ax = far_c - near_c

            def is_left(p, centre):
                r = p - centre
                return ax[0] * r[1] - ax[1] * r[0] > 0.0

            tl, tr = ("A", "B") if is_left(enu[0], far_c) else ("B", "A")
            bl, br = ("C", "D") if is_left(enu[2], near_c) else ("D", "C")
            ends_out[rwy] = {
                role: [round(llh[k][0], 9), round(llh[k][1], 9), round(llh[k][2], 3)]
                for role, k in zip(CORNER_ROLES, (tr, tl, bl, br))
            }
        if not ends_out:
            if not any(k.startswith(icao + "/") for k in excluded):
                excluded[icao] = "no runway ends"
            else:
                reasons = sorted({excluded.pop(k) for k in list(excluded) if k.startswith(icao + "/")})
                excluded[icao] = "all runway ends excluded: " + "; ".join(reasons)
            continue
        pts = np.array([p for e in ends_out.values() for p in e.values()])
        ecef = geodetic_to_ecef(pts[:, 0], pts[:, 1], pts[:, 2])
        extent = float(np.max(np.linalg.norm(ecef[:, None] - ecef[None], axis=-1)))
        if extent > rules["max_airport_extent_m"]:
            excluded[icao] = (
                f"runway corners spread over {extent / 1000:.0f} km "
                f"(> {rules['max_airport_extent_m'] / 1000:.0f} km): not one airport"
            )
            continue
        airports[icao] = ends_out
    return {
        "source": f"{source_name} of the LARD project (DEEL, https://github.com/deel-ai/LARD)",
        "license": "MIT; the notice and attribution are in LICENSE-LARD.txt beside this file",
        "corner_order": "TR far-right, TL far-left, BL threshold-left, BR threshold-right, "
        "as seen approaching the runway end; [latitude deg, longitude deg, altitude m] WGS84",
        "exclusion_rules": {k: list(v) if isinstance(v, tuple) else v for k, v in rules.items()},
        "excluded": excluded,
        "airports": airports,
    }


# --------------------------------------------------------------------------- runtime model


@dataclass(frozen=True)
class RunwayEnd:
    """One landing direction of a runway, in its airport's ENU frame (metres, z = 0 plane).

    ``corners``: (4, 3) float64 in order TR, TL, BL, BR (z = 0);
    ``ltp``: (3,) landing threshold point = midpoint of BL, BR;
    ``axis``: (3,) unit vector threshold -> far end; ``left``: (3,) unit vector to the left;
    ``heading_deg``: true azimuth of ``axis`` (0 = north, clockwise);
    ``length_m``, ``width_m`` (mean of both ends); ``physical``: index into ``Airport.runways``.
    """

    designator: str
    suffix: str
    corners: np.ndarray
    ltp: np.ndarray
    axis: np.ndarray
    left: np.ndarray
    heading_deg: float
    length_m: float
    width_m: float
    physical: int


@dataclass(frozen=True)
class PhysicalRunway:
    """A runway strip drawn once whatever ends the database lists.

    Runway frame: origin ``origin`` (threshold centre of end ``ends[0]``), ``x`` along
    ``axis`` (0..length), ``y`` along ``left`` (-width/2..width/2); ENU metres.
    """

    origin: np.ndarray
    axis: np.ndarray
    left: np.ndarray
    length_m: float
    width_m: float
    ends: tuple[str, ...]


@dataclass(frozen=True)
class Airport:
    """An airport: ENU origin (geodetic), its runway ends (by designator) and physical runways."""

    icao: str
    lat0: float
    lon0: float
    alt0: float
    ends: dict[str, RunwayEnd]
    runways: tuple[PhysicalRunway, ...]

    def enu_to_geodetic(self, enu) -> np.ndarray:
        """ENU metres ``(..., 3)`` of this airport -> WGS84 ``(..., 3)`` (lat deg, lon deg, alt m)."""
        return ecef_to_geodetic(enu_to_ecef(enu, self.lat0, self.lon0, self.alt0))


def airport_from_table(icao: str, ends_llh: dict[str, dict[str, list[float]]]) -> Airport:
    """Build an :class:`Airport` from one airport entry of the derived table."""
    pts = np.array([c for e in ends_llh.values() for c in e.values()], dtype=np.float64)
    ecef_all = geodetic_to_ecef(pts[:, 0], pts[:, 1], pts[:, 2])
    lat0, lon0, _ = ecef_to_geodetic(ecef_all.mean(axis=0))
    alt0 = float(pts[:, 2].mean())
    ends: dict[str, RunwayEnd] = {}
    runways: list[PhysicalRunway] = []
    phys_keys: list[np.ndarray] = []  # (4, 2) corners of each physical runway, for dedup
    for rwy in sorted(ends_llh):
        c = np.array([ends_llh[rwy][r] for r in CORNER_ROLES], dtype=np.float64)
        enu = ecef_to_enu(geodetic_to_ecef(c[:, 0], c[:, 1], c[:, 2]), lat0, lon0, alt0)
        enu[:, 2] = 0.0  # flat world, see module docstring
        ltp = (enu[2] + enu[3]) / 2
        far = (enu[0] + enu[1]) / 2
        axis = far - ltp
        length = float(np.linalg.norm(axis))
        axis = axis / length
        left = np.array([-axis[1], axis[0], 0.0])
        width = float((np.linalg.norm(enu[1] - enu[0]) + np.linalg.norm(enu[2] - enu[3])) / 2)
        # the reverse end of a runway already seen has the same corner set
        phys = None
        for i, key in enumerate(phys_keys):
            d = np.linalg.norm(key[:, None, :] - enu[None, :, :2], axis=-1)
            if np.all(d.min(axis=1) < 1.0):
                phys = i
                break
        if phys is None:
            phys = len(runways)
            phys_keys.append(enu[:, :2].copy())
            runways.append(PhysicalRunway(ltp.copy(), axis.copy(), left.copy(), length, width, (rwy,)))
        else:
            r = runways[phys]
            runways[phys] = PhysicalRunway(r.origin, r.axis, r.left, r.length_m, r.width_m, r.ends + (rwy,))
        parsed = parse_designator(rwy)
        ends[rwy] = RunwayEnd(
            designator=rwy,
            suffix=parsed[1] if parsed else "",
            corners=enu,
            ltp=ltp,
            axis=axis,
            left=left,
            heading_deg=math.degrees(math.atan2(axis[0], axis[1])) % 360.0,
            length_m=length,
            width_m=width,
            physical=phys,
        )
    return Airport(icao, float(lat0), float(lon0), alt0, ends, tuple(runways))


def load_table(path: str | Path | None = None) -> dict[str, Any]:
    """The derived runway table (default: the one shipped in the package), validated."""
    p = Path(path) if path is not None else TABLE_PATH
    table = load_json(p)
    if not isinstance(table, dict) or not isinstance(table.get("airports"), dict):
        raise UserError(f"{p}: expected an object with an 'airports' mapping")
    for icao, ends in table["airports"].items():
        if not isinstance(ends, dict) or not ends:
            raise UserError(f"{p}: airports.{icao}: expected a non-empty mapping of runway ends")
        for rwy, corners in ends.items():
            if not isinstance(corners, dict) or sorted(corners) != sorted(CORNER_ROLES):
                raise UserError(f"{p}: airports.{icao}.{rwy}: expected corners {', '.join(CORNER_ROLES)}")
            for role, v in corners.items():
                if not (isinstance(v, list) and len(v) == 3 and all(isinstance(x, (int, float)) for x in v)):
                    raise UserError(f"{p}: airports.{icao}.{rwy}.{role}: expected [lat, lon, alt] numbers")
    return table


@lru_cache(maxsize=4)
def load_airports(path: str | None = None) -> dict[str, Airport]:
    """ICAO -> :class:`Airport` for every airport of the derived table (cached)."""
    table = load_table(path)
    return {icao: airport_from_table(icao, ends) for icao, ends in sorted(table["airports"].items())}
