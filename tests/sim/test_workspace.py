import numpy as np

from dualarm_sim.task.kinematics import grasp_feasible
from dualarm_sim.task.workspace import compute_workspace, load_or_compute, workspace_for


def test_spaces_are_nonempty_and_mutual_is_the_intersection(cell):
    ws = workspace_for(cell)
    sizes = ws.sizes()
    assert min(sizes.values()) > 0
    mutual = set(ws.mutual.tolist())
    assert mutual <= set(np.flatnonzero(ws.reach[0]).tolist())
    assert mutual <= set(np.flatnonzero(ws.reach[1]).tolist())
    assert mutual == set(np.flatnonzero(ws.reach[0] & ws.reach[1]).tolist())
    assert sizes["union"] == sizes["left"] + sizes["right"] - sizes["mutual"]


def test_nominal_cell_is_close_to_the_papers_177_handover_points(cell):
    # Not tuned to match: the paper's own arms and limits differ in details we do not know.
    assert 150 <= workspace_for(cell).sizes()["mutual"] <= 230


def test_default_cell_is_mirror_symmetric(cell):
    ws = workspace_for(cell)
    left = {tuple(c) for c in ws.cells[ws.reach[0]]}
    right = {tuple(c) for c in ws.cells[ws.reach[1]]}
    assert {(-i, j) for i, j in left} == right  # mirror about x = 0 swaps the arms
    assert {(i, -j) for i, j in left} == left  # mirror about y = 0 keeps each arm's space


def test_every_point_is_feasible_by_ik_and_its_neighbours_outside_are_not(cell):
    ws = workspace_for(cell)
    z = ws.grasp_height
    for arm in (0, 1):
        inside = np.column_stack([ws.points[ws.reach[arm]], np.full(ws.reach[arm].sum(), z)])
        assert grasp_feasible(cell, arm, inside).all()
    outside = np.array([[0.3, 0.0, z], [0.0, 0.3, z], [-0.21, 0.0, z]])
    assert not grasp_feasible(cell, 0, outside).any()
    assert (ws.index_of(outside[:, :2]) == -1).all()


def test_index_of_maps_points_back_to_their_index(cell):
    ws = workspace_for(cell)
    jitter = np.random.default_rng(0).uniform(-0.004, 0.004, ws.points.shape)
    assert (ws.index_of(ws.points + jitter) == np.arange(ws.size)).all()


def test_workspace_is_cached_on_disk_and_a_damaged_cache_is_recomputed(cell, tmp_path, monkeypatch):
    monkeypatch.setenv("DUALARM_CACHE", str(tmp_path))
    fresh = load_or_compute(cell)
    files = list(tmp_path.glob(f"workspace-{cell.hash}.npz"))
    assert len(files) == 1
    again = load_or_compute(cell)
    assert (again.cells == fresh.cells).all() and (again.reach == fresh.reach).all()
    files[0].write_bytes(b"not a zip file")
    repaired = load_or_compute(cell)
    assert (repaired.mutual == compute_workspace(cell).mutual).all()
