"""The printable sheet of markers: each black square at cell.toml's side, readable by the detector."""

from __future__ import annotations

import cv2
import numpy as np
from PIL import Image

from dualarm_sim.cli import main
from dualarm_sim.perception.marker_sheet import MM_PER_INCH, write_sheet
from dualarm_sim.perception.markers import DICTIONARY, GOAL_ID, GRIPPER_IDS


def _square_sides_mm(png: np.ndarray, dpi: int) -> dict[int, float]:
    gray = cv2.cvtColor(png[..., :3], cv2.COLOR_RGB2GRAY)
    detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(DICTIONARY), cv2.aruco.DetectorParameters())
    corners, ids, _ = detector.detectMarkers(gray)
    return {
        int(i): float(np.mean(np.linalg.norm(q - np.roll(q, -1, axis=0), axis=1))) * MM_PER_INCH / dpi
        for q, i in zip((c.reshape(4, 2) for c in corners), [] if ids is None else ids.ravel(), strict=False)
    }


def test_the_sheet_prints_each_card_at_its_true_size(cell, tmp_path):
    dpi = 200
    path = write_sheet(cell, tmp_path / "markers.png", dpi=dpi)
    image = np.asarray(Image.open(path).convert("RGB"))
    a4_px = np.array([297, 210]) / MM_PER_INCH * dpi
    assert np.all(np.abs(np.array(image.shape[:2]) - a4_px) <= 1)  # A4
    sides = _square_sides_mm(image, dpi)
    assert set(sides) == {GOAL_ID, *GRIPPER_IDS}
    one_px = MM_PER_INCH / dpi
    assert abs(sides[GOAL_ID] - 1e3 * cell.markers.goal_size) < one_px
    for i in GRIPPER_IDS:
        assert abs(sides[i] - 1e3 * cell.markers.gripper_size) < one_px


def test_the_markers_command_writes_a_pdf(tmp_path, capsys):
    out = tmp_path / "sheet.pdf"
    assert main(["markers", "--out", str(out)]) == 0
    assert out.read_bytes().startswith(b"%PDF") and "print it at 100 %" in capsys.readouterr().out
