"""Runway table and geodesy (evidence.data.runways)."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from evidence.data.runways import (
    TABLE_PATH,
    derive_table,
    ecef_to_enu,
    ecef_to_geodetic,
    enu_to_ecef,
    geodetic_to_ecef,
    load_airports,
    load_table,
    parse_designator,
)
from evidence.errors import UserError

#: the LARD runway database (MIT licence, tests/data/LICENSE-LARD.txt) the shipped table derives from,
#: kept with the tests so that its reproduction is checked on every clone
SHARED_DB = Path(__file__).resolve().parent / "data" / "lard_runways_database.json"


def test_geodetic_to_ecef_known_points_and_round_trip():
    a, f = 6378137.0, 1 / 298.257223563
    np.testing.assert_allclose(geodetic_to_ecef(0.0, 0.0, 0.0), [a, 0, 0], atol=1e-6)
    np.testing.assert_allclose(geodetic_to_ecef(90.0, 0.0, 0.0), [0, 0, a * (1 - f)], atol=1e-6)
    np.testing.assert_allclose(geodetic_to_ecef(0.0, 90.0, 100.0), [0, a + 100.0, 0], atol=1e-6)
    np.testing.assert_allclose(geodetic_to_ecef(0.0, 180.0, 0.0), [-a, 0, 0], atol=1e-6)
    rng = np.random.default_rng(0)
    llh = np.c_[rng.uniform(-89, 89, 50), rng.uniform(-180, 180, 50), rng.uniform(-100, 20000, 50)]
    back = ecef_to_geodetic(geodetic_to_ecef(llh[:, 0], llh[:, 1], llh[:, 2]))
    np.testing.assert_allclose(back[:, :2], llh[:, :2], atol=1e-10)
    np.testing.assert_allclose(back[:, 2], llh[:, 2], atol=1e-4)


def test_database_ecef_is_spherical_so_the_geodetic_coordinates_are_used():
    """The database's ECEF ``position`` is on a sphere (R = 6371010 m + altitude), not WGS84:
    the table keeps the geodetic coordinates, which is what LARD's own labelling uses."""
    db = json.loads(SHARED_DB.read_text())
    for ends in db.values():
        for corners in ends.values():
            for c in corners.values():
                lat, lon = math.radians(c["coordinate"]["latitude"]), math.radians(c["coordinate"]["longitude"])
                p = np.array([c["position"][k] for k in "xyz"])
                r = 6371010.0 + c["coordinate"]["altitude"]
                sph = r * np.array([math.cos(lat) * math.cos(lon), math.cos(lat) * math.sin(lon), math.sin(lat)])
                assert np.linalg.norm(p - sph) < 0.01


def test_shipped_table_is_reproducible_from_the_database():
    shipped = load_table()
    assert derive_table(json.loads(SHARED_DB.read_text())) == shipped


def test_enu_round_trip_and_curvature():
    lat0, lon0, alt0 = 47.45, 8.56, 420.0
    enu = np.array([[0.0, 5000.0, 0.0], [-1200.0, 300.0, 55.0]])
    ecef = enu_to_ecef(enu, lat0, lon0, alt0)
    np.testing.assert_allclose(ecef_to_enu(ecef, lat0, lon0, alt0), enu, atol=1e-6)
    # a point 5 km due north at the same ellipsoidal height lies ~d^2/2R below the tangent plane
    p = geodetic_to_ecef(lat0 + 5000.0 / 111200.0, lon0, alt0)
    e = ecef_to_enu(p, lat0, lon0, alt0)
    assert abs(e[0]) < 1e-6
    assert e[1] == pytest.approx(5000.0, rel=2e-3)
    assert e[2] == pytest.approx(-5000.0**2 / (2 * 6.37e6), rel=0.02)


def _local_en(lat, lon, lat0, lon0):
    """Equirectangular east/north metres: an independent (approximate) oracle."""
    return np.array([(lon - lon0) * 111320.0 * math.cos(math.radians(lat0)), (lat - lat0) * 110574.0])


def test_table_corner_roles_are_geometric():
    table = load_table()
    assert set(table["excluded"]) == {"FAKE", "RANG", "RANG_2"}
    n_ends = 0
    for icao, ends in table["airports"].items():
        for rwy, c in ends.items():
            n_ends += 1
            lat0, lon0 = c["BL"][0], c["BL"][1]
            P = {k: _local_en(v[0], v[1], lat0, lon0) for k, v in c.items()}
            near, far = (P["BL"] + P["BR"]) / 2, (P["TL"] + P["TR"]) / 2
            axis = far - near
            azimuth = math.degrees(math.atan2(axis[0], axis[1])) % 360
            number = parse_designator(rwy)[0]
            assert abs((azimuth - 10 * number + 180) % 360 - 180) < 30, (icao, rwy)

            def left(p, centre):
                r = p - centre
                return axis[0] * r[1] - axis[1] * r[0] > 0

            assert left(P["TL"], far) and not left(P["TR"], far), (icao, rwy)
            assert left(P["BL"], near) and not left(P["BR"], near), (icao, rwy)
    assert (len(table["airports"]), n_ends) == (59, 127)


def test_airports_share_physical_runways_between_reverse_ends():
    ap = load_airports()["ZBAA"]
    assert ap.ends["01"].physical == ap.ends["19"].physical
    assert ap.ends["18L"].physical == ap.ends["36R"].physical
    assert ap.ends["01"].physical != ap.ends["36R"].physical
    assert len(ap.runways) == 2
    # the reverse end's threshold is the far end of the other, corners swapped accordingly
    a, b = ap.ends["01"], ap.ends["19"]
    np.testing.assert_allclose(a.corners[0], b.corners[2], atol=1e-6)  # TR(01) = BL(19)
    np.testing.assert_allclose(a.corners[1], b.corners[3], atol=1e-6)  # TL(01) = BR(19)
    assert (a.heading_deg - b.heading_deg) % 360 == pytest.approx(180.0, abs=0.01)
    # 01 and 36R are parallel (ZBAA's two parallel runways), about 1.5 km apart
    assert abs(a.heading_deg - ap.ends["36R"].heading_deg) < 0.5
    sep = abs(float((ap.ends["36R"].ltp - a.ltp) @ a.left))
    assert 1000 < sep < 2500
    for e in ap.ends.values():
        np.testing.assert_allclose(e.corners[:, 2], 0.0)
        assert 3000 < e.length_m < 4000 and 40 < e.width_m < 70


def test_parse_designator():
    assert parse_designator("09L") == (9, "L")
    assert parse_designator("4R") == (4, "R")
    assert parse_designator("36") == (36, "")
    assert parse_designator("RH") is None
    assert parse_designator("37") is None


def test_load_table_rejects_malformed(tmp_path):
    p = tmp_path / "t.json"
    p.write_text(json.dumps({"airports": {"ABCD": {"09": {"TR": [1, 2, 3]}}}}))
    with pytest.raises(UserError, match=r"airports\.ABCD\.09"):
        load_table(p)
    p.write_text("[]")
    with pytest.raises(UserError, match="airports"):
        load_table(p)


def test_derive_table_names_a_broken_entry():
    with pytest.raises(UserError, match="XXXX/09"):
        derive_table({"XXXX": {"09": {"A": {}}}})


def test_table_file_is_shipped_in_the_package_with_its_licence():
    assert TABLE_PATH.exists()
    lic = TABLE_PATH.with_name("LICENSE-LARD.txt").read_text()
    assert "MIT License" in lic and "LARD" in lic and "Permission is hereby granted" in lic
