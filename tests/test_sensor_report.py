"""The sensor report: probe geometry, labels per tile, files and headline (sim.sensors.report)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sim.sensors.probes import PROBE_MATERIALS, probe_scene, probe_tiles, tile_pixels
from sim.sensors.report import ReportConfig, headline, intel_rms_m, run_report, summarise
from sim.sensors.report_files import write_report
from transcg.geometry import D435, vector_angles


@pytest.mark.parametrize("angle", [0.0, 35.0, 70.0])
def test_probe_tiles_face_the_camera_at_the_incidence_angle(angle):
    tiles = probe_tiles(0.8, angle)
    assert [t.name for t in tiles] == list(PROBE_MATERIALS)
    for t in tiles:
        # atan2(|a×b|, a·b), not arccos: at 0° arccos turned rounding noise of 1e-12 in the cosine
        # into 1.2e-6° on an AMD EPYC; atan2 is within 1.5e-14° at 0, 35 and 70° (measured there)
        assert np.degrees(vector_angles(-t.c_cam, t.n_cam)) == pytest.approx(angle, abs=1e-9)
        assert t.c_cam[2] == pytest.approx(0.8)
        assert abs(t.x_cam @ t.n_cam) < 1e-9 and abs(t.y_cam @ t.n_cam) < 1e-9
    with pytest.raises(ValueError, match="angle_deg"):
        probe_tiles(0.8, 90.0)


def test_tile_pixels_agree_with_the_tracer():
    from sim.sensors import trace_references

    size = (160, 90)
    K = D435.scaled_K(*size)
    scene, T, tiles = probe_scene(0.6, 35.0, cover_seed=1)
    refs = trace_references(scene, T, K, size)
    truth = tile_pixels(tiles, K, size)
    for name in ("opaque", "clear", "metal"):
        m, z = truth[name]
        assert m.sum() > 150, name
        assert np.abs(refs.first_m[m] - z[m]).max() < 1e-3, name  # the analytic face is what the rays hit
    assert refs.transparent[truth["clear"][0]].all() and not refs.transparent[truth["opaque"][0]].any()


def test_intel_rms_formula():
    assert intel_rms_m(1.0, 640.0) == pytest.approx(1.0 * 0.08 / (640.0 * 0.05))
    assert intel_rms_m(2.0, 640.0) == pytest.approx(4 * intel_rms_m(1.0, 640.0))


def test_report_on_one_probe(tmp_path):
    cfg = ReportConfig(distances_m=(0.7,), angles_deg=(0.0,), size=(160, 90))
    result = run_report(cfg)
    cells = result["cells"]
    assert len(cells) == 3 * len(PROBE_MATERIALS)
    by = {(c["sensor"], c["material"]): summarise([c]) for c in cells}
    for sensor in ("d435", "d435_preview", "l515"):
        assert by[(sensor, "opaque")]["correct"] > 0.9, sensor
        assert by[(sensor, "clear")]["failed"] > 0.8, sensor
        s = by[(sensor, "opaque")]
        assert abs(sum(s[r] for r in ("missing", "seen_through", "reflection", "correct", "other")) - 1) < 1e-6
    assert by[("l515", "clear")]["seen_through"] > 0.8  # the ToF ranges the table through the pane
    paths = write_report(result, tmp_path)
    names = {p.name for p in paths}
    assert {"sensor_report.csv", "sensor_report.md", "rates_vs_distance_d435.png", "rates_vs_angle_l515.png"} <= names
    rows = (tmp_path / "sensor_report.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + len(cells) and rows[0].startswith("sensor,quality,material")
    assert (tmp_path / "rates_vs_angle_d435.png").read_bytes()[:4] == b"\x89PNG"
    head = headline(result)
    json.dumps(head)
    assert head["d435_opaque_missing"] < 0.05 and head["l515_clear_failed"] > 0.8


def test_report_config_errors():
    with pytest.raises(ValueError, match="distances_m"):
        ReportConfig(distances_m=(0.05,))
    with pytest.raises(ValueError, match="angles_deg"):
        ReportConfig(angles_deg=(95.0,))
    with pytest.raises(ValueError, match="size"):
        ReportConfig(size=(16, 9))
