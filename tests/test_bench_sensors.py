"""``rapid-app bench sensors`` at the quick sizes: every row has a throughput in its unit
(rays or pairs), a peer (Newton's camera for depth, OpenCV for SGM), and a per-item ratio."""

import pytest

from rapid_app.bench import expand, format_rate, format_table, run_benchmarks


def test_sensor_benchmarks_report_throughput_and_peers():
    pytest.importorskip("newton")
    pytest.importorskip("cv2")
    names = expand(["sensors"])
    assert names == ["depth", "sgm", "stereo-sgm", "camera"]
    all_rows = run_benchmarks(names, "cpu", repeats=1, warmup=0, quick=True)
    cams = [r for r in all_rows if r["benchmark"] == "camera"]
    # the whole camera stage in both modes, per frame of 4 drones
    assert [r["size"] for r in cams] == ["analytic:160x120:4", "sgm:160x120:4"]
    assert all(r["unit"] == "frames" and r["items"] == 4 and r["median_s"] > 0 for r in cams)
    rows = {r["benchmark"]: r for r in all_rows if r["benchmark"] != "camera"}
    d = rows["depth"]
    assert d["unit"] == "rays" and d["items"] == 16 * 64 * 64 and d["peer"] == "newton SensorCamera"
    assert d["peer_device"] == "cpu" and d["throughput"] == pytest.approx(d["items"] / d["median_s"])
    for name in ("sgm", "stereo-sgm"):
        r = rows[name]
        assert r["unit"] == "pairs" and r["items"] == 4 and r["peer_items"] == 4
        # ratio compares time per pair, whatever share of the pairs the peer ran
        per_peer = r["peer_median_s"] / r["peer_items"]
        assert r["ratio"] == pytest.approx(per_peer / r["per_item_s"])
    table = format_table(all_rows)
    # the prefix follows the machine's speed (a slow CI runner gives "k rays/s"), so check the
    # table carries each row's own formatted rate
    assert format_rate(d["throughput"], "rays") in table and "rays/s" in table
    assert "pairs/s" in table


def test_format_rate_prefixes():
    assert format_rate(1.234e9, "rays") == "1.23 G rays/s"
    assert format_rate(2.5e6, "rays") == "2.5 M rays/s"
    assert format_rate(640.0, "pairs") == "640 pairs/s"
