"""Loading pybullet_data's descriptions says nothing a user cannot act on."""

import logging
from pathlib import Path

import numpy as np
import pybullet_data

from contactflow.geometry.description import _xml_1_0
from contactflow.geometry.meshes import load_object_mesh

DATA = Path(pybullet_data.getDataPath())


def test_a_urdf_declaring_xml_version_0_0_loads_without_a_parser_error(caplog):
    path = DATA / "cube_small.urdf"
    assert path.read_bytes().lstrip().startswith(b'<?xml version="0.0"')  # what pybullet_data ships
    load_object_mesh.cache_clear()
    with caplog.at_level(logging.DEBUG):
        vertices, faces = load_object_mesh(str(path))
    assert not [r for r in caplog.records if r.name.startswith("yourdfpy")]  # was "Unsupported version '0.0'"
    np.testing.assert_allclose(vertices.max(0) - vertices.min(0), [0.05, 0.05, 0.05], atol=1e-6)  # the 5 cm cube
    assert len(faces) == 12


def test_only_the_version_of_the_declaration_changes():
    assert _xml_1_0(b'<?xml version="0.0" ?>\n<robot name="a" version="0.0"/>') == (
        b'<?xml version="1.0" ?>\n<robot name="a" version="0.0"/>')
    assert _xml_1_0(b"<robot/>") == b"<robot/>"
