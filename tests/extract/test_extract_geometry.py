"""URDF/SDF forward kinematics and the z-buffer rasterizer."""

import numpy as np
import pybullet
import pybullet_data
import pytest
import trimesh

from contactflow.core.camera import Camera
from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.core.transforms import pose_from_pos_quat
from contactflow.geometry.description import decimate_by_clustering, load_robot_model, sdf_to_urdf
from contactflow.geometry.zbuffer import render_depth_ids


@pytest.mark.parametrize("description", ["franka_panda/panda.urdf", "kuka_iiwa/kuka_with_gripper2.sdf"])
def test_forward_kinematics_matches_pybullet_link_frames(description):
    path = f"{pybullet_data.getDataPath()}/{description}"
    model = load_robot_model(path, "collision", 0.0)
    cid = pybullet.connect(pybullet.DIRECT)
    try:
        body = pybullet.loadSDF(path, physicsClientId=cid)[0] if path.endswith(".sdf") else \
            pybullet.loadURDF(path, useFixedBase=True, physicsClientId=cid)
        rng = np.random.default_rng(0)
        q = {}
        for j in range(pybullet.getNumJoints(body, physicsClientId=cid)):
            info = pybullet.getJointInfo(body, j, physicsClientId=cid)
            if info[2] != pybullet.JOINT_FIXED:
                q[info[1].decode()] = float(rng.uniform(-0.4, 0.4) if info[2] == pybullet.JOINT_REVOLUTE else 0.02)
                pybullet.resetJointState(body, j, q[info[1].decode()], physicsClientId=cid)
        fk = model.forward_kinematics({k: np.array([v]) for k, v in q.items()})
        for j in range(pybullet.getNumJoints(body, physicsClientId=cid)):
            link = pybullet.getJointInfo(body, j, physicsClientId=cid)[12].decode()
            s = pybullet.getLinkState(body, j, computeForwardKinematics=True, physicsClientId=cid)
            np.testing.assert_allclose(fk[link][0], pose_from_pos_quat(np.array(s[4]), np.array(s[5])), atol=1e-5)
    finally:
        pybullet.disconnect(cid)


def test_joint_names_that_do_not_match_the_description_are_rejected():
    model = load_robot_model(f"{pybullet_data.getDataPath()}/franka_panda/panda.urdf", "collision", 0.0)
    with pytest.raises(ValidationError, match="missing"):
        model.joint_values(["panda_joint1"], np.zeros((3, 1)))
    with pytest.raises(ValidationError, match="unknown"):
        model.joint_values(list(model.movable_joints) + ["elbow"], np.zeros((3, len(model.movable_joints) + 1)))


def test_missing_description_file_is_a_file_format_error(tmp_path):
    with pytest.raises(FileFormatError):
        load_robot_model(str(tmp_path / "nope.urdf"))


def test_sdf_conversion_keeps_every_link_and_joint():
    path = f"{pybullet_data.getDataPath()}/kuka_iiwa/kuka_with_gripper2.sdf"
    xml = sdf_to_urdf(path)
    assert xml.count("<link ") == 15 and xml.count("<joint ") == 14


def _square(z, half=0.1):
    v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]], float)
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def test_fronto_parallel_square_renders_its_depth_and_id():
    cam = Camera.from_fov(64, 48, 60)
    v, f = _square(1.0)
    r = render_depth_ids(v, f, np.array([7, 7]), cam)
    assert r.mask.any()
    np.testing.assert_allclose(r.depth[r.mask], 1.0, atol=1e-6)
    assert set(np.unique(r.ids[r.mask])) == {7}
    # the square spans +-0.1 m at 1 m: |u - cx| <= fx * 0.1
    cols = np.nonzero(r.mask.any(0))[0]
    assert cols.min() >= np.ceil(cam.cx - cam.fx * 0.1) and cols.max() <= np.floor(cam.cx + cam.fx * 0.1)


def test_nearest_triangle_wins_where_two_overlap():
    cam = Camera.from_fov(64, 48, 60)
    v1, f1 = _square(2.0, 0.2)
    v2, f2 = _square(1.0, 0.05)
    r = render_depth_ids(np.concatenate([v1, v2]), np.concatenate([f1, f2 + 4]), np.array([1, 1, 2, 2]), cam)
    center = r.ids[24, 32]
    assert center == 2 and abs(r.depth[24, 32] - 1.0) < 1e-6
    assert r.ids[24, 35] == 1 and abs(r.depth[24, 35] - 2.0) < 1e-5  # outside the small square


def test_perspective_correct_depth_on_a_tilted_plane():
    cam = Camera.from_fov(80, 60, 60)
    v = np.array([[-0.3, -0.3, 1.0], [0.3, -0.3, 1.0], [0.3, 0.3, 2.0], [-0.3, 0.3, 2.0]])
    r = render_depth_ids(v, np.array([[0, 1, 2], [0, 2, 3]]), np.zeros(2, int), cam)
    rows, cols = np.nonzero(r.mask)
    pts = cam.unproject(np.stack([cols, rows], 1).astype(float), r.depth[rows, cols].astype(float))
    # every pixel's point lies on the plane z = 1.5 + (y / 0.6) * 1.0 * ... (plane through the 4 vertices)
    n = np.cross(v[1] - v[0], v[3] - v[0])
    assert np.abs((pts - v[0]) @ (n / np.linalg.norm(n))).max() < 1e-4


def test_triangles_behind_the_camera_are_not_drawn():
    cam = Camera.from_fov(32, 24, 60)
    v, f = _square(-1.0)
    assert not render_depth_ids(v, f, np.zeros(2, int), cam).mask.any()


def test_vertex_clustering_keeps_the_shape_of_a_dense_sphere():
    m = trimesh.creation.icosphere(subdivisions=5, radius=0.1)
    v, f = decimate_by_clustering(np.asarray(m.vertices), np.asarray(m.faces), 0.01)
    assert len(f) < len(m.faces) / 5
    assert np.abs(np.linalg.norm(v, axis=1) - 0.1).max() < 0.006
