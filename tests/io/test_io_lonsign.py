"""The longitude-sign evidence a bag's GPS message carries (zone and letter fields)."""

from __future__ import annotations

from pathlib import Path

import bagmaker as bm
import numpy as np
import pytest

from imunav.geo import latlon_to_utm
from imunav.io import load


@pytest.mark.parametrize("fmt", ["ros1", "mcap"])
def test_bag_gps_zone_field_tells_the_lost_sign(tmp_path: Path, fmt: str) -> None:
    """A GPS message (zone and letter fields) whose longitude lost its sign, without a raw
    sentence or UTM coordinates: the zone field (19, Boston's) says so."""
    ros1 = fmt == "ros1"
    s = bm.store(ros1)
    stamp, lat, lon, alt = bm.gps_truth(8)
    e, n, z, b = latlon_to_utm(lat, lon)
    msgs = bm.gps_msgs(s, ros1, stamp, lat, lon, alt, flip_lon_sign=True,
                       utm=(np.zeros_like(e), np.zeros_like(n), z, b))
    for m in msgs:
        m.gpgga_read = ""
    p = bm.write(tmp_path / "z", fmt, [("/gps", bm.GPS_TYPE, s, msgs, list(stamp))])
    rec = load(p)
    np.testing.assert_allclose(rec.gps.lon_deg, lon, atol=1e-12)
    assert any("zone 19" in w for w in rec.warnings)
