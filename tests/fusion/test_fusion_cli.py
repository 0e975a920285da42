"""``imunav fuse``: the files it writes (columns exactly as documented), on a simulated
drive written as a ROS 1 bag and as a ROS 2 bag of standard messages; bad options and
inputs become one-line errors with exit code 2."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from imunav.cli import main
from imunav.fusion.summary import FUSED_COLUMNS
from imunav.sim import simulate, write_run


@pytest.fixture(scope="module")
def drive_files(tmp_path_factory):
    out = tmp_path_factory.mktemp("fuse_drive")
    run = simulate("driving", seed=4, duration_s=240.0)
    paths = write_run(run, out, ("ros1", "standard"))
    return run, paths


def _rows(path):
    with open(path, newline="", encoding="utf-8") as f:
        r = csv.reader(f)
        head = next(r)
        return head, np.array([[float(x) for x in row] for row in r])


def test_fuse_writes_its_four_files(drive_files, tmp_path, capsys):
    run, paths = drive_files
    bag = next(p for p in paths if str(p).endswith(".bag"))
    out = tmp_path / "out"
    assert main(["fuse", str(bag), "-o", str(out), "--outages", "10,30",
                 "--withhold", "100:130", "--lever-arm=-0.9,0,-1.4"]) == 0
    text = capsys.readouterr().out
    assert "outage 30 s" in text and "mounting (estimated)" in text
    head, rows = _rows(out / "fused.csv")
    assert tuple(head) == FUSED_COLUMNS
    imu = run.recording.imu
    assert rows.shape == (len(imu), len(FUSED_COLUMNS))
    np.testing.assert_allclose(rows[:, 1], imu.stamp_s, atol=1e-6)
    np.testing.assert_allclose(rows[:, 0], imu.stamp_s - imu.stamp_s[0], atol=1e-4)
    # the fused track follows the truth within the GPS's few metres
    tr = run.truth
    d = np.hypot(rows[:, 5] - tr.pos_e_m, rows[:, 6] - tr.pos_n_m)
    assert np.sqrt(np.mean(d ** 2)) < 4.0
    # true heading of the car, clockwise from north, against the vehicle's truth
    dy = (rows[:, 10] - np.degrees(tr.vehicle_yaw_rad) + 180.0) % 360.0 - 180.0
    assert np.sqrt(np.mean(dy[tr.speed_mps > 1.0] ** 2)) < 0.5
    used = rows[:, 15] == 1
    assert not used[(rows[:, 0] >= 100.0) & (rows[:, 0] < 130.0)].any()
    doc = json.loads((out / "fuse.json").read_text())
    assert doc["fixes"]["used"] == int(used.sum())
    assert doc["fixes"]["withheld"] >= 20
    assert doc["quality"] in ("ok", "doubtful")
    assert doc["settings"]["withhold"] == [[100.0, 130.0]]
    outages = json.loads((out / "outages.json").read_text())
    assert [d["duration_s"] for d in outages["durations"]] == [10.0, 30.0]
    assert outages["reference"] == "gps"
    shead, srows = _rows(out / "states.csv")
    assert shead[:4] == ["t", "stamp", "gyro_bias_x_radps", "gyro_bias_x_radps_sigma"]
    assert "mount_yaw_deg_sigma" in shead and srows.shape[1] == len(shead)


def test_fuse_standard_messages_forward_only_given_mount(drive_files, tmp_path):
    run, paths = drive_files
    bag = next(p for p in paths if str(p).endswith("_standard"))
    out = tmp_path / "o2"
    assert main(["fuse", str(bag), "-o", str(out), "--no-smooth", "--mount", "0,0,1.5",
                 "--outages", "none", "--gps-lag", "0"]) == 0
    doc = json.loads((out / "fuse.json").read_text())
    assert doc["smoothed"] is False
    assert doc["mounting"]["source"] == "given"
    assert abs(doc["mounting"]["yaw_deg"] - 1.5) < 1e-9
    assert json.loads((out / "outages.json").read_text())["durations"] == []


def test_fuse_with_calibration_reports_the_magnetometer(drive_files, tmp_path, capsys):
    """--calibration (a calibration.json of `imunav calibrate` on the simulated circles)
    adds the magnetic heading; fuse.json says whether it was used, its score and the
    declination."""
    _, paths = drive_files
    bag = next(p for p in paths if str(p).endswith(".bag"))
    circles = simulate("circles", seed=0)
    cpaths = write_run(circles, tmp_path / "circles", ("ros1",))
    cbag = next(p for p in cpaths if str(p).endswith(".bag"))
    cal = tmp_path / "calibration.json"
    assert main(["calibrate", str(cbag), "-o", str(cal)]) == 0
    out = tmp_path / "om"
    assert main(["fuse", str(bag), "-o", str(out), "--calibration", str(cal),
                 "--outages", "none", "--lever-arm=-0.9,0,-1.4"]) == 0
    assert "magnetic heading: used" in capsys.readouterr().out
    doc = json.loads((out / "fuse.json").read_text())
    m = doc["magnetometer"]
    assert m["available"] and m["used"] and m["mode"] == "auto"
    assert m["mean_nis"] <= m["nis_limit"] and m["tested"] > 300
    assert abs(m["declination_deg"] + 14.1) < 0.5
    assert doc["settings"]["mag_calibration"]
    assert main(["fuse", str(bag), "-o", str(tmp_path / "om2"), "--calibration",
                 str(cal), "--mag-aiding", "off", "--outages", "none", "--scale-factors"]) == 0
    doc = json.loads((tmp_path / "om2" / "fuse.json").read_text())
    assert not doc["magnetometer"]["used"] and doc["magnetometer"]["reason"] == "turned off"
    # --scale-factors: six more states, in fuse.json (ppm) and states.csv
    assert doc["settings"]["estimate_scale_factors"] is True
    assert len(doc["gyro_scale_ppm"]) == 3 and all(s > 0 for s in doc["acc_scale_sigma_ppm"])
    head, _ = _rows(tmp_path / "om2" / "states.csv")
    assert "gyro_scale_z" in head and "acc_scale_z_sigma" in head


@pytest.mark.parametrize("args,needle", [
    (["--calibration", "nope.json"], "nope.json"),
    (["--mag-aiding", "maybe"], "--mag-aiding"),
    (["--declination", "400"], "--declination"),
    (["--mount", "1,2"], "--mount"),
    (["--withhold", "50:20"], "--withhold"),
    (["--outages", "ten"], "--outages"),
    (["--lever-arm", "1,x,0"], "--lever-arm"),
    (["--gps-lag", "9"], "--gps-lag"),
])
def test_bad_options_are_one_line_errors(drive_files, tmp_path, capsys, args, needle):
    _, paths = drive_files
    bag = next(p for p in paths if str(p).endswith(".bag"))
    assert main(["fuse", str(bag), "-o", str(tmp_path / "x"), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]


def test_no_gps_is_a_one_line_error(tmp_path, capsys):
    run = simulate("stationary", seed=1, duration_s=30.0)
    from dataclasses import replace

    from imunav.io.writers import write_ros1_bag

    rec = replace(run.recording, gps=None)
    p = tmp_path / "imu_only.bag"
    write_ros1_bag(rec, p)
    assert main(["fuse", str(p), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "GPS" in err[0]
