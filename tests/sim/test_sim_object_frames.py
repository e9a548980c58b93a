"""ObjectTrack geometry: the mesh_path file, posed by the track, lies on the rendered object."""

import numpy as np
import pytest


@pytest.mark.parametrize("obj", ["toys/prism", "duck"])
def test_the_posed_mesh_file_lies_on_the_segmented_depth_points(obj):
    import trimesh
    from scipy.spatial import cKDTree

    from contactflow.core.transforms import transform_points
    from contactflow.geometry.meshes import load_object_mesh
    from contactflow.sim.config import SimConfig
    from contactflow.sim.runner import simulate_episode

    ep = simulate_episode(SimConfig(objects=(obj,), num_frames=9, width=160, height=120, distractors=(0, 0)), 3)
    stream = ep.camera_stream(None)
    track = ep.objects[obj]
    v, f = load_object_mesh(str(track.mesh_path), float(track.mesh_scale))
    surface, _ = trimesh.sample.sample_surface(trimesh.Trimesh(v, f, process=False), 20000, seed=0)
    checked = 0
    for t in range(len(track.poses)):
        mask = np.isin(stream.segmentation[t], stream.label_ids("object/"))
        if mask.sum() < 20:
            continue  # hidden behind the gripper
        checked += 1
        pts = stream.camera.cam_to_world(stream.camera.depth_to_pointmap(np.asarray(stream.depth[t], np.float32))[mask])
        dist = cKDTree(transform_points(track.poses[t], surface)).query(pts)[0]
        # a bare mesh is recentred when loaded: without T_link_file the toys were 120-200 mm off
        assert np.median(dist) < 0.003, (obj, t, np.median(dist))
    assert checked >= 2
