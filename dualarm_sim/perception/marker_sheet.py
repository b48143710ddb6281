"""`dualarm markers`: the printed cards the camera measures, on one A4 sheet at true size.

The goal card (laid on the table where the block must go) and the two gripper fiducials (glued on each
gripper servo's top, their printed rows along the gripper), each with its black square at the side
cell.toml's [markers] gives. Print at 100 % ("actual size", no fit to page), measure each black square
with a ruler and, if a printer scaled it, write the measured sides into cell.toml: the camera measures
poses from them.
"""

from __future__ import annotations

from pathlib import Path

from dualarm_sim.config import CellConfig
from dualarm_sim.perception.markers import GOAL_ID, GRIPPER_IDS, card_image, card_side

A4_MM = (210.0, 297.0)
MARGIN_MM = 20.0
GAP_MM = 25.0
MM_PER_INCH = 25.4


def cards(config: CellConfig) -> list[tuple[str, int, float]]:
    """(label, marker id, black square's side m) of every card the cell uses."""
    m = config.markers
    return [
        ("goal card: lay it flat on the table where the block must go", GOAL_ID, m.goal_size),
        ("left gripper: glue it on the servo's top, its rows along the gripper", GRIPPER_IDS[0], m.gripper_size),
        ("right gripper: glue it on the servo's top, its rows along the gripper", GRIPPER_IDS[1], m.gripper_size),
    ]


def write_sheet(config: CellConfig, path: str | Path, dpi: int = 300) -> Path:
    """The A4 sheet as PDF, PNG or SVG (by the suffix); a PNG at `dpi`. Returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    width, height = A4_MM
    fig = plt.figure(figsize=(width / MM_PER_INCH, height / MM_PER_INCH))
    top = height - MARGIN_MM
    fig.text(
        MARGIN_MM / width,
        top / height,
        "dualarm markers: print at 100 % (actual size)",
        fontsize=12,
        weight="bold",
        va="top",
    )
    top -= 12.0
    for label, marker_id, size in cards(config):
        side_mm = 1e3 * card_side(size)
        ax = fig.add_axes(((MARGIN_MM) / width, (top - side_mm) / height, side_mm / width, side_mm / height))
        ax.imshow(card_image(marker_id), interpolation="nearest", extent=(0, 1, 0, 1))
        ax.set_xticks([])
        ax.set_yticks([])
        for spine in ax.spines.values():  # a thin cut line round the white quiet zone
            spine.set_linewidth(0.3)
            spine.set_linestyle((0, (2, 2)))
        fig.text(
            (MARGIN_MM + side_mm + 6.0) / width,
            (top - 2.0) / height,
            f"{label}\nArUco 4x4 id {marker_id}; black square {1e3 * size:.1f} mm\n"
            f"(cell.toml [markers]): measure it after printing",
            fontsize=8,
            va="top",
        )
        top -= side_mm + GAP_MM
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
