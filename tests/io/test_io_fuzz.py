"""Mutated valid inputs (truncated, flipped bytes, reordered / duplicated / dropped rows,
extra topics and columns) end in a result or a one-line ImunavError, never a traceback;
through ``imunav.cli.main`` too: a non-zero exit code and one line on stderr."""

from __future__ import annotations

import shutil
from pathlib import Path

import bagmaker as bm
import numpy as np
import pytest
import tablemaker as tm
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from imunav.errors import ImunavError
from imunav.io import info_text, load


@pytest.fixture(scope="module")
def originals(tmp_path_factory) -> dict[str, Path]:
    """Valid files of each kind: bags with the `record -a` topics in the three storages,
    MATLAB IMU and GPS tables, a plain GPS CSV with a raw sentence column."""
    d = tmp_path_factory.mktemp("orig")
    out: dict[str, Path] = {}
    for fmt in ("ros1", "sqlite3", "mcap"):
        ros1 = fmt == "ros1"
        s = bm.store(ros1)
        tr = bm.imu_truth(120)
        g = bm.gps_truth(4)
        p = bm.write(d / f"b_{fmt}", fmt, bm.record_a_topics(s, ros1, tr.stamp_ns) + [
            ("/imu", bm.VN_TYPE, s, bm.vn_msgs(s, ros1, tr), list(tr.stamp_ns)),
            ("/gps", bm.GPS_TYPE, s, bm.gps_msgs(s, ros1, *g), list(g[0]))])
        if fmt != "ros1":  # the one storage file of the bag directory, read on its own
            f = next(p.glob("*.db3" if fmt == "sqlite3" else "*.mcap"))
            p = shutil.copy(f, d / f.name)
        out[fmt] = Path(p)
    tr = bm.imu_truth(60)
    gstamp, lat, lon, alt = bm.gps_truth(5)
    out["matlab_imu"] = tm.matlab_imu(d / "imu.csv", tr, tr.stamp_ns + 1000)
    out["matlab_gps"] = tm.matlab_gps(d / "gps.csv", gstamp, lat, lon, alt, gstamp + 1000, gga=True)
    out["bagpy_gps"] = tm.bagpy_gps(d / "bp.csv", gstamp, lat, lon, alt, gstamp + 1000)
    return out


def _check(path: Path) -> None:
    try:
        rec = load(path)
    except ImunavError as err:
        msg = str(err)
        assert msg and "\n" not in msg and "Traceback" not in msg, msg
        return
    info_text(rec)  # the summary of whatever was read works too


BINARY = ["ros1", "sqlite3", "mcap"]
TABLES = ["matlab_imu", "matlab_gps", "bagpy_gps"]

_SETTINGS = settings(max_examples=40, deadline=None, derandomize=True,
                     suppress_health_check=[HealthCheck.function_scoped_fixture,
                                            HealthCheck.too_slow])


@_SETTINGS
@given(kind=st.sampled_from(BINARY), cut=st.floats(0.0, 1.0),
       flips=st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(1, 255)), max_size=6))
def test_mutated_bags(originals, tmp_path_factory, kind: str, cut: float, flips) -> None:
    data = bytearray(originals[kind].read_bytes())
    for where, x in flips:
        i = min(int(where * len(data)), len(data) - 1)
        data[i] ^= x
    data = data[: max(1, int(cut * len(data)))] if cut < 0.98 else data
    p = tmp_path_factory.mktemp("m") / originals[kind].name
    p.write_bytes(bytes(data))
    _check(p)


@_SETTINGS
@given(kind=st.sampled_from(TABLES), data=st.data())
def test_mutated_tables(originals, tmp_path_factory, kind: str, data) -> None:
    lines = originals[kind].read_text().splitlines()
    head, rows = lines[0], lines[1:]
    op = data.draw(st.sampled_from(["reorder", "duplicate", "drop", "extra_column", "flip_chars",
                                    "truncate", "blank_cells", "no_header"]))
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    if op == "reorder":
        rows = [rows[i] for i in rng.permutation(len(rows))]
    elif op == "duplicate":
        rows = rows + [rows[i] for i in rng.integers(0, len(rows), 5)]
    elif op == "drop":
        rows = [r for r in rows if rng.random() > 0.5]
    elif op == "extra_column":
        name = data.draw(st.sampled_from(["extra", "time2", "Latitude_std", "x", "stamp", "VNYMR2"]))
        head = head + "," + name
        vals = data.draw(st.sampled_from(["1.5", "abc", "", "2024/01/01/00:00:00.0", "$GPGGA,1"]))
        rows = [r + "," + vals for r in rows]
    elif op == "flip_chars":
        text = "\n".join(rows)
        b = bytearray(text.encode())
        for _ in range(data.draw(st.integers(1, 20))):
            b[int(rng.integers(0, len(b)))] = int(rng.integers(32, 127))
        rows = b.decode(errors="replace").split("\n")
    elif op == "truncate":
        text = "\n".join(rows)
        rows = text[: int(rng.integers(0, len(text)))].split("\n")
    elif op == "blank_cells":
        rows = [",".join("" if rng.random() < 0.2 else c for c in r.split(",")) for r in rows]
    elif op == "no_header":
        head = ""
    p = tmp_path_factory.mktemp("t") / originals[kind].name
    p.write_text("\n".join(([head] if head else []) + rows) + "\n")
    _check(p)


@pytest.mark.parametrize("kind", BINARY + TABLES)
def test_cli_on_damaged_input_one_line(originals, tmp_path: Path, capsys, kind: str) -> None:
    from imunav.cli import main

    src = originals[kind]
    raw = src.read_bytes()
    for j, blob in enumerate((raw[: len(raw) // 3], raw[:40], bytes(b ^ 0x5A for b in raw[:4096]))):
        p = tmp_path / f"{j}_{src.name}"
        p.write_bytes(blob)
        code = main(["info", str(p)])
        err = capsys.readouterr().err.strip().splitlines()
        errors = [e for e in err if ": error:" in e]
        assert "Traceback" not in "\n".join(err)
        if code != 0:
            assert len(errors) == 1 and str(p.name) in errors[0], err
