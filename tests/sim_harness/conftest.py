"""Tiny hand-made objects for the harness tests: a 5 cm cylinder ("cup": rim on top, body
around, base below) and a small box, built from trimesh primitives into object folders."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from model.data.mesh import LabelledObject
from model.data.regions import REGION_INDEX

CYL_RADIUS = 0.025
CYL_HEIGHT = 0.10
RIM_BAND = 0.01


def make_cylinder(folder, radius=CYL_RADIUS, height=CYL_HEIGHT, name="cyl_test"):
    """A closed cylinder standing on z = 0; faces of the top 1 cm (and the top cap) are
    ``rim``, the bottom cap ``base``, the rest of the wall ``body``."""
    v, f = _banded_cylinder(radius, height)
    m = trimesh.Trimesh(v, f, process=True)
    n, c = m.face_normals, m.triangles_center
    lab = np.full(len(m.faces), REGION_INDEX["body"])
    lab[c[:, 2] > height - RIM_BAND] = REGION_INDEX["rim"]
    lab[n[:, 2] > 0.9] = REGION_INDEX["rim"]
    lab[n[:, 2] < -0.9] = REGION_INDEX["base"]
    LabelledObject(name, "cup", 0, m, lab, mass=0.2, friction=0.8).save(folder)
    return folder


def _banded_cylinder(radius, height, sections=48):
    """A watertight cylinder whose wall has a ring of vertices at the rim band's bottom."""
    ang = np.linspace(0, 2 * np.pi, sections, endpoint=False)
    ring = np.stack([radius * np.cos(ang), radius * np.sin(ang)], 1)
    levels = [0.0, height - RIM_BAND, height]
    verts = [np.c_[ring, np.full(sections, z)] for z in levels]
    verts = np.concatenate(verts + [[[0, 0, 0]], [[0, 0, height]]])
    bottom_c, top_c = len(verts) - 2, len(verts) - 1
    faces = []
    for li in range(len(levels) - 1):
        for i in range(sections):
            a, b = li * sections + i, li * sections + (i + 1) % sections
            c, d = a + sections, b + sections
            faces += [[a, b, d], [a, d, c]]
    top = (len(levels) - 1) * sections
    for i in range(sections):
        faces.append([bottom_c, (i + 1) % sections, i])
        faces.append([top_c, top + i, top + (i + 1) % sections])
    return verts, np.array(faces)


def make_box(folder, extents=(0.06, 0.04, 0.08), name="box_test"):
    m = trimesh.creation.box(extents=extents)
    m.apply_translation([0, 0, extents[2] / 2])
    m = m.subdivide().subdivide()
    n = m.face_normals
    lab = np.full(len(m.faces), REGION_INDEX["body"])
    lab[n[:, 2] > 0.9] = REGION_INDEX["rim"]
    lab[n[:, 2] < -0.9] = REGION_INDEX["base"]
    LabelledObject(name, "container", 0, m, lab, mass=0.15, friction=0.8).save(folder)
    return folder


@pytest.fixture(scope="session")
def cylinder_folder(tmp_path_factory):
    return make_cylinder(tmp_path_factory.mktemp("objects") / "cyl_test")


@pytest.fixture(scope="session")
def box_folder(tmp_path_factory):
    return make_box(tmp_path_factory.mktemp("objects") / "box_test")
