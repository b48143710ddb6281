"""The committed scene folder (assets/scene/): plain MuJoCo opens it, it is the compiled nominal cell at
cell.toml's sizes with a `park` keyframe, and it is what its command writes today."""

from __future__ import annotations

import subprocess
import sys

import mujoco
import numpy as np
import pytest

from dualarm_sim.config import ARMS, load_config
from dualarm_sim.physics.cell_scene import compile_cell
from dualarm_sim.physics.scene_file import HASHED_ASSET, PARK_KEY, SCENE_DIR, SCENE_XML, file_name, main
from dualarm_sim.task.moves import park_pose

pytestmark = pytest.mark.physics

COMMITTED = SCENE_DIR / SCENE_XML


@pytest.fixture(scope="module")
def cell_model(cell):
    return compile_cell(cell)


@pytest.fixture(scope="module")
def scene():
    return mujoco.MjModel.from_xml_path(str(COMMITTED))


def _parked(model: mujoco.MjModel) -> mujoco.MjData:
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, PARK_KEY))
    mujoco.mj_forward(model, data)
    return data


def _site(model: mujoco.MjModel, data: mujoco.MjData, name: str) -> np.ndarray:
    """The site the simulator names `name` (left/grasp), found by the name the file gives it."""
    return data.site_xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, file_name(name))]


def _masked(xml: str) -> str:
    """The XML with its content-hashed asset file names blanked: an encoder's byte changes rename them."""
    return HASHED_ASSET.sub("<asset>", xml)


def _differences(folder, committed=SCENE_DIR) -> list[str]:
    """What differs between two scene folders: the XML (asset names aside), the decoded assets, the files."""
    found = []
    new, old = (f / SCENE_XML for f in (folder, committed))
    if _masked(new.read_text()) != _masked(old.read_text()):
        found.append("scene.xml")
    a, b = (mujoco.MjModel.from_xml_path(str(p)) for p in (new, old))
    for field in ("tex_data", "mesh_vert", "mesh_face"):
        x, y = getattr(a, field), getattr(b, field)
        if x.shape != y.shape or not np.allclose(x, y):
            found.append(field)
    for f in (folder, committed):
        named = set(HASHED_ASSET.findall(f.joinpath(SCENE_XML).read_text())) | {SCENE_XML}
        if {p.name for p in f.iterdir()} != named:
            found.append(f"{f}: files beside scene.xml that it does not name, or named ones missing")
    return found


def test_committed_scene_loads_with_mujoco_alone():
    # No project code and no dm_control on the way: what the viewer or `simulate` would do.
    probe = (
        "import sys; sys.modules['dm_control'] = sys.modules['dualarm_sim'] = None; import mujoco; "
        f"m = mujoco.MjModel.from_xml_path({str(COMMITTED)!r}); print(m.nbody, m.nkey)"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=SCENE_DIR)
    assert done.returncode == 0, done.stderr
    assert int(done.stdout.split()[1]) == 1


def test_committed_scene_has_the_compiled_cells_parts(scene, cell_model):
    m = cell_model.model
    for count in ("nbody", "ngeom", "njnt", "nu", "nq", "nsite", "ncam", "nmesh", "ntex", "neq", "ntendon"):
        assert getattr(scene, count) == getattr(m, count), count
    assert [scene.body(i).name for i in range(scene.nbody)] == [file_name(m.body(i).name) for i in range(m.nbody)]
    np.testing.assert_allclose(scene.body_mass, m.body_mass, rtol=1e-9)
    np.testing.assert_allclose(scene.actuator_gainprm, m.actuator_gainprm, rtol=1e-9)


def test_park_keyframe_puts_each_grasp_site_where_the_cell_parks_it(cell, scene, cell_model):
    data = mujoco.MjData(cell_model.model)
    for arm in range(len(ARMS)):
        data.qpos[cell_model.joint_qpos[arm]] = park_pose(cell, arm)
    mujoco.mj_forward(cell_model.model, data)
    parked = _parked(scene)
    for arm, name in enumerate(ARMS):
        expected = data.site_xpos[cell_model.site(arm, "grasp")]
        np.testing.assert_allclose(_site(scene, parked, f"{name}/grasp"), expected, atol=1e-6)
        assert expected[2] > cell.arm.shoulder_height + cell.arm.humerus / 2  # parked high, not at the zero
        # The servos are told to hold the pose, the gripper open.
        ctrl = parked.ctrl[cell_model.joint_actuators[arm]]
        np.testing.assert_allclose(ctrl, park_pose(cell, arm), atol=1e-9)
        assert parked.ctrl[cell_model.gripper_actuator[arm]] == pytest.approx(cell.arm.gripper_opening)


def test_park_keyframe_stands_the_block_on_the_table(scene):
    parked = _parked(scene)
    bottom = _site(scene, parked, "block/block")
    assert bottom[2] == pytest.approx(0.0, abs=1e-9)
    block = mujoco.mj_name2id(scene, mujoco.mjtObj.mjOBJ_BODY, file_name("block/"))
    np.testing.assert_allclose(parked.xmat[block].reshape(3, 3)[:, 2], [0, 0, 1], atol=1e-9)


def test_scene_arms_have_cell_tomls_link_lengths(cell, scene):
    a = cell.arm
    parked = _parked(scene)
    for arm, name in enumerate(ARMS):

        def span(start: str, end: str, name: str = name) -> float:
            ends = (_site(scene, parked, f"{name}/{site}") for site in (start, end))
            return float(np.linalg.norm(np.subtract(*ends)))

        assert span("shoulder", "elbow") == pytest.approx(a.humerus, abs=1e-9)
        assert span("elbow", "wrist") == pytest.approx(a.forearm, abs=1e-9)
        assert span("wrist", "grasp") == pytest.approx(a.wrist_to_grasp, abs=1e-9)
        base = _site(scene, parked, f"{name}/base")
        np.testing.assert_allclose(base, [cell.bases[arm].x, cell.bases[arm].y, 0.0], atol=1e-9)
        assert _site(scene, parked, f"{name}/shoulder")[2] == pytest.approx(a.shoulder_height, abs=1e-9)


def test_committed_scene_is_what_its_command_writes(tmp_path, capsys):
    assert main(["--out", str(tmp_path)]) == 0
    assert capsys.readouterr().out.strip() == str(tmp_path / SCENE_XML)
    assert _differences(tmp_path) == [], "stale: run python -m dualarm_sim.physics.scene_file"


def test_a_changed_cell_gives_a_different_scene(cell_file, tmp_path):
    assert main(["--out", str(tmp_path / "scene"), "--cell", str(cell_file(humerus="humerus = 0.100"))]) == 0
    assert _differences(tmp_path / "scene") == ["scene.xml"]
    changed = load_config(tmp_path / "cell.toml")
    assert f"config hash {changed.hash}" in (tmp_path / "scene" / SCENE_XML).read_text()


def test_rewriting_a_folder_leaves_no_stale_assets(cell_file, tmp_path):
    out = tmp_path / "scene"
    taller_brick = cell_file(size="size = [0.0318, 0.0318, 0.0200]")
    main(["--out", str(out), "--cell", str(taller_brick)])
    assert "mesh_vert" in _differences(out)
    main(["--out", str(out)])
    assert _differences(out) == []


def test_an_out_that_is_a_file_is_one_line_and_exit_code_2(tmp_path, capsys):
    file = tmp_path / "taken"
    file.write_text("")
    with pytest.raises(SystemExit) as exit_:
        main(["--out", str(file)])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--out" in err and "is a file" in err
