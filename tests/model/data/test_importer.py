"""igsf-data import-acronym on a tiny synthetic ACRONYM file: a y-up, off-centre,
centimetre-unit "mug" (cylinder + box handle) with hand-made grasps, imported, rendered
and loaded by the training dataset."""
import json
import pickle

import h5py
import numpy as np
import pytest
import trimesh

from model.data.acronym import contacts_from_mesh, read_acronym_h5
from model.data.affordancenet import AFFORDANCES
from model.data.cli import main
from model.data.dataset import GraspViewDataset
from model.data.importer import ImportConfig, ImportFailure, placement, up_rotation
from model.data.mesh import LabelledObject
from model.data.regions import REGION_INDEX
from model.geometry import centre_to_base, grasp_frame

RADIUS, HEIGHT = 0.03, 0.10  # the mug body (m), centred on the origin, axis +z
HANDLE_CENTRE, HANDLE_EXTENTS = (0.045, 0.0, 0.0), (0.02, 0.012, 0.05)
SCALE = 0.01  # the mesh file is in centimetres, as ShapeNetSem models are in odd units
#: The ACRONYM (scaled mesh) frame: y up, off the origin. Maps our z-up frame into it.
TO_ACRONYM = np.eye(4)
TO_ACRONYM[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]  # z -> y
TO_ACRONYM[:3, 3] = [0.3, -0.2, 0.5]
CLASS_ID = "Mug_0123abc"


def mug_metres():
    body = trimesh.creation.cylinder(radius=RADIUS, height=HEIGHT, sections=24)
    handle = trimesh.creation.box(extents=HANDLE_EXTENTS)
    handle.apply_translation(HANDLE_CENTRE)
    return trimesh.util.concatenate([body, handle]), len(body.faces)


def side_grasps():
    """Grasp-centre poses (mug frame): 16 stable grasps around the body above and below
    the handle (approach towards the axis, closing tangential), one across the handle,
    one top-down across the body, and one failed grasp in the air."""
    t = []
    for z in (0.035, -0.035):
        for th in np.linspace(0, 2 * np.pi, 8, endpoint=False):
            g = np.eye(4)
            g[:3, :3] = grasp_frame(-np.array([np.cos(th), np.sin(th), 0.0]),
                                    np.array([-np.sin(th), np.cos(th), 0.0]))
            g[:3, 3] = [0, 0, z]
            t.append(g)
    handle = np.eye(4)
    handle[:3, :3] = grasp_frame(np.array([-1.0, 0, 0]), np.array([0, 1.0, 0]))
    handle[:3, 3] = HANDLE_CENTRE
    top = np.eye(4)
    top[:3, :3] = grasp_frame(np.array([0, 0, -1.0]), np.array([0, 1.0, 0]))
    top[:3, 3] = [0, 0, 0.04]
    air = np.eye(4)
    air[:3, 3] = [0.3, 0.3, 0.3]
    t += [handle, top, air]
    success = np.array([1.0] * 18 + [0.0])
    return np.array(t), success


def write_acronym(path, object_file="meshes/Mug/0123abc.obj", mass=0.31, friction=0.8):
    """A grasp file as ACRONYM ships them (byte strings, float labels, no igsf group)."""
    centres, success = side_grasps()
    base = TO_ACRONYM[None] @ centre_to_base(centres)
    with h5py.File(path, "w") as f:
        f["object/file"] = np.bytes_(object_file)
        f["object/scale"] = np.float64(SCALE)
        if mass is not None:
            f["object/mass"] = np.float64(mass)
        f["object/friction"] = np.float64(friction)
        f["gripper/type"] = np.bytes_("franka_panda")
        f["grasps/transforms"] = base
        f["grasps/qualities/flex/object_in_gripper"] = success
        f["grasps/qualities/flex/object_motion_during_shaking_linear"] = np.zeros(len(base))
    return path


def handle_faces(mesh_scaled):
    """Which faces of the scaled ACRONYM-frame mesh are the handle (by geometry)."""
    c = trimesh.transform_points(mesh_scaled.triangles_center, np.linalg.inv(TO_ACRONYM))
    return c[:, 0] > RADIUS + 0.004


@pytest.fixture(scope="module")
def acronym(tmp_path_factory):
    """``mesh_root``, a grasps folder with one file, and a per-face regions .npy."""
    root = tmp_path_factory.mktemp("acronym")
    mesh, _ = mug_metres()
    raw = mesh.copy()
    raw.apply_transform(TO_ACRONYM)
    raw.apply_scale(1 / SCALE)
    (root / "meshes" / "Mug").mkdir(parents=True)
    raw.export(root / "meshes" / "Mug" / "0123abc.obj")
    (root / "grasps").mkdir()
    h5 = write_acronym(root / "grasps" / f"{CLASS_ID}_{SCALE}.h5")
    loaded = trimesh.load(root / "meshes" / "Mug" / "0123abc.obj", force="mesh")
    loaded.apply_scale(SCALE)
    regions = np.where(handle_faces(loaded), "handle", "body")
    np.save(root / "regions.npy", regions)
    return {"root": root, "h5": h5, "regions": root / "regions.npy",
            "n_handle": int((regions == "handle").sum()), "faces": len(loaded.faces)}


@pytest.fixture(scope="module")
def imported(acronym, tmp_path_factory):
    out = tmp_path_factory.mktemp("real")
    rc = main(["import-acronym", "--grasps", str(acronym["root"] / "grasps"),
               "--mesh-root", str(acronym["root"]), "--out", str(out),
               "--regions", str(acronym["regions"]), "--up", "y"])
    assert rc == 0
    return out / f"{CLASS_ID}_{SCALE}"


def run(args, capsys):
    rc = main(["import-acronym", *args])
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    return rc, out, err


# ------------------------------------------------------------------------ placement


@pytest.mark.parametrize("up", ["x", "y", "z", "-x", "-y", "-z"])
def test_up_rotation_turns_the_up_axis_onto_z(up):
    r = up_rotation(up)
    axis = {"x": 0, "y": 1, "z": 2}[up[-1]]
    u = np.zeros(3)
    u[axis] = -1.0 if up.startswith("-") else 1.0
    np.testing.assert_allclose(r @ u, [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)


def test_placement_stands_the_model_on_z0_centred():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(50, 3)) + [5, -3, 2]
    t = placement(v, "y")
    p = v @ t[:3, :3].T + t[:3, 3]
    assert p[:, 2].min() == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose((p.min(0) + p.max(0))[:2] / 2, 0, atol=1e-12)
    np.testing.assert_allclose(np.ptp(p[:, 2]), np.ptp(v[:, 1]))  # y was up


# ------------------------------------------------------------------------- import


def test_import_writes_an_upright_object_folder(imported, acronym):
    meta = json.loads((imported / "object.json").read_text())
    assert meta["category"] == "mug" and isinstance(meta["seed"], int)
    assert meta["mass"] == pytest.approx(0.31) and meta["friction"] == pytest.approx(0.8)
    assert set(meta["regions"]) == {"handle", "body"}
    assert meta["source"]["object_file"] == "meshes/Mug/0123abc.obj"
    assert meta["source"]["regions"]["kind"] == "npy"

    obj = LabelledObject.load(imported)
    lo, hi = obj.mesh.bounds
    assert lo[2] == pytest.approx(0.0, abs=1e-6)
    assert hi[2] - lo[2] == pytest.approx(HEIGHT, abs=1e-6)  # metres, standing along +z
    np.testing.assert_allclose((lo + hi)[:2] / 2, 0, atol=1e-6)
    assert (obj.face_regions == REGION_INDEX["handle"]).sum() == acronym["n_handle"]
    assert len(obj.mesh.faces) == acronym["faces"]


def test_grasps_move_with_the_mesh_and_still_lie_on_it(imported):
    gs = read_acronym_h5(imported / "grasps.h5")
    assert gs.complete is True and len(gs) == 19
    np.testing.assert_array_equal(gs.success, [True] * 18 + [False])
    obj = LabelledObject.load(imported)
    c = gs.centres
    # The top-down grasp (approach -y in ACRONYM's y-up frame) now approaches along -z,
    # and the ring grasps are horizontal at 0.015 m and 0.085 m above the table.
    np.testing.assert_allclose(c[17, :3, 2], [0, 0, -1], atol=1e-9)
    np.testing.assert_allclose(c[:16, 2, 2], 0, atol=1e-9)
    np.testing.assert_allclose(np.sort(np.unique(np.round(c[:16, 2, 3], 6))), [0.015, 0.085])
    # Every stable grasp closes on the mesh: both fingers touch it, the centre between.
    contacts = contacts_from_mesh(c, None, obj.mesh)
    assert np.isfinite(contacts[:18]).all() and not np.isfinite(contacts[18]).any()
    width = np.linalg.norm(contacts[:, 0] - contacts[:, 1], axis=1)
    np.testing.assert_allclose(width[:16], 2 * RADIUS, atol=2e-3)  # 24-gon body
    assert width[16] == pytest.approx(HANDLE_EXTENTS[1], abs=1e-6)
    np.testing.assert_allclose(contacts[:18].mean(axis=1), c[:18, :3, 3], atol=2e-3)
    # ... and the file keeps what it found, with the regions the fingers touch.
    np.testing.assert_allclose(gs.contacts[:18], contacts[:18], atol=1e-6)  # OBJ digits
    assert tuple(gs.contact_regions[16]) == (REGION_INDEX["handle"],) * 2
    assert (gs.contact_regions[:16] == REGION_INDEX["body"]).all()
    # The recorded placement maps the ACRONYM grasps onto ours.
    t = np.array(json.loads((imported / "object.json").read_text())["source"]["transform"])
    centres, _ = side_grasps()
    np.testing.assert_allclose(t[None] @ TO_ACRONYM[None] @ centres, c, atol=1e-9)


def test_imported_folder_renders_views_and_trains(imported):
    root = imported.parent
    assert main(["views", "--root", str(root), "--views", "3"]) == 0
    ds = GraspViewDataset(root, num_points=256, progress=False)
    assert len(ds) == 3
    items = [ds[i] for i in range(len(ds))]
    assert sum(float(it["grasp_pos"].sum()) for it in items) > 0
    regions = set(np.concatenate([it["regions"].numpy() for it in items]).tolist())
    assert regions <= {REGION_INDEX["body"], REGION_INDEX["handle"]}
    assert REGION_INDEX["body"] in regions


def test_second_run_keeps_the_folder(imported, acronym, capsys):
    before = (imported / "grasps.h5").stat().st_mtime_ns
    rc, out, _ = run(["--grasps", str(acronym["h5"]), "--mesh-root", str(acronym["root"]),
                      "--out", str(imported.parent), "--up", "y"], capsys)
    assert rc == 0 and "0 imported, 1 kept" in out
    assert (imported / "grasps.h5").stat().st_mtime_ns == before
    rows = [json.loads(x) for x in (imported.parent / "import_log.jsonl").read_text().splitlines()]
    assert [r["status"] for r in rows] == ["imported", "kept"]


def test_stopped_import_is_redone_and_defaults_fill_in(acronym, tmp_path, capsys):
    out = tmp_path / "real"
    h5 = write_acronym(tmp_path / "Mug_0123abc_nomass.h5", mass=None)
    (out / ".Mug_0123abc_nomass.partial").mkdir(parents=True)  # a run stopped here
    rc, printed, _ = run(["--grasps", str(h5), "--mesh-root", str(acronym["root"]),
                          "--out", str(out), "--category", "cup"], capsys)
    assert rc == 0 and "1 imported" in printed
    assert not (out / ".Mug_0123abc_nomass.partial").exists()
    meta = json.loads((out / "Mug_0123abc_nomass" / "object.json").read_text())
    assert meta["category"] == "cup" and meta["regions"] == {"body": "body.obj"}
    assert meta["mass"] > 0 and meta["source"]["mass_from"] == "default"
    # --up z (the default) on a y-up model: upright is then along y, as asked.
    lo, hi = LabelledObject.load(out / "Mug_0123abc_nomass").mesh.bounds
    assert hi[1] - lo[1] == pytest.approx(HEIGHT, abs=1e-6)


def test_affordancenet_labels_transfer_onto_the_mesh(acronym, tmp_path, capsys):
    """A labelled cloud of the same mug in AffordanceNet's frame (y up, unit sphere, a
    quarter turn of yaw away) gives the handle faces the handle region."""
    mesh, n_body = mug_metres()
    pts, face = trimesh.sample.sample_surface(mesh, 2048, seed=1)
    is_handle = face >= n_body
    pts = (pts - pts.mean(0)) / np.linalg.norm(pts - pts.mean(0), axis=1).max()
    yaw = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    pts = pts @ yaw.T
    partnet = np.stack([pts[:, 0], pts[:, 2], -pts[:, 1]], 1)  # z up -> y up
    label = {a: np.zeros((len(pts), 1)) for a in AFFORDANCES}
    label["grasp"][is_handle] = 1.0
    label["wrap_grasp"][~is_handle] = 1.0
    rec = {"shape_id": "4242", "semantic class": "Mug", "affordance": ["grasp", "wrap_grasp"],
           "full_shape": {"coordinate": partnet, "label": label}}
    pkl = tmp_path / "full_shape_val_data.pkl"
    pkl.write_bytes(pickle.dumps([rec]))

    out = tmp_path / "real"
    rc, printed, err = run(["--grasps", str(acronym["h5"]), "--mesh-root", str(acronym["root"]),
                            "--out", str(out), "--up", "y", "--regions", str(pkl),
                            "--shape-id", "4242"], capsys)
    assert rc == 0, err
    assert "poorly" not in err
    obj = LabelledObject.load(out / f"{CLASS_ID}_{SCALE}")
    truth = obj.mesh.triangles_center[:, 0] > obj.mesh.bounds[1, 0] - HANDLE_EXTENTS[0] - 1e-3
    got = obj.face_regions == REGION_INDEX["handle"]
    assert (got == truth).mean() > 0.95
    note = json.loads((out / f"{CLASS_ID}_{SCALE}" / "object.json").read_text())["source"]
    assert note["regions"]["kind"] == "affordancenet" and note["regions"]["shape_id"] == "4242"
    assert note["regions"]["yaw_deg"] == pytest.approx(270.0)  # undoes the quarter turn
    assert note["regions"]["overlay"] < 0.05

    rc, _, err = run(["--grasps", str(acronym["h5"]), "--mesh-root", str(acronym["root"]),
                      "--out", str(tmp_path / "x"), "--regions", str(pkl),
                      "--shape-id", "99"], capsys)
    assert rc == 1 and "'99' is not in" in err and "4242" in err


# ------------------------------------------------------------------------- errors


def test_missing_mesh_is_a_clear_error_and_the_rest_go_on(acronym, tmp_path, capsys):
    grasps = tmp_path / "grasps"
    grasps.mkdir()
    write_acronym(grasps / "Mug_0123abc_1.h5")
    write_acronym(grasps / "Mug_gone_1.h5", object_file="meshes/Mug/gone.obj")
    write_acronym(grasps / "Bottle_0123abc_1.h5")
    rc, out, err = run(["--grasps", str(grasps), "--mesh-root", str(acronym["root"]),
                        "--out", str(tmp_path / "real"), "--classes", "mug"], capsys)
    assert rc == 1
    assert "missing mesh" in err and "gone.obj" in err
    assert "2 grasp files: 1 imported, 0 kept" in out and "1 failed" in out
    assert not (tmp_path / "real" / "Bottle_0123abc_1").exists()  # filtered out

    rc, out, _ = run(["--grasps", str(grasps), "--mesh-root", str(acronym["root"]),
                      "--out", str(tmp_path / "one"), "--limit", "1"], capsys)
    assert rc == 0 and "1 grasp file: 1 imported" in out  # Bottle_... sorts first


def test_files_not_in_acronym_layout_are_clear_errors(acronym, tmp_path, capsys):
    no_grasps = tmp_path / "Mug_a_1.h5"
    with h5py.File(no_grasps, "w") as f:
        f["object/file"] = "meshes/Mug/0123abc.obj"
    not_hdf5 = tmp_path / "Mug_b_1.h5"
    not_hdf5.write_text("not an HDF5 file\n")
    for path, words in ((no_grasps, "not in ACRONYM layout"), (not_hdf5, "not an HDF5 file")):
        rc, _, err = run(["--grasps", str(path), "--mesh-root", str(acronym["root"]),
                          "--out", str(tmp_path / "real")], capsys)
        assert rc == 1 and words in err and path.name in err


def test_regions_of_the_wrong_length_are_a_clear_error(acronym, tmp_path, capsys):
    short = tmp_path / "short.npy"
    np.save(short, np.zeros(acronym["faces"] - 1, dtype=np.int64))
    rc, _, err = run(["--grasps", str(acronym["h5"]), "--mesh-root", str(acronym["root"]),
                      "--out", str(tmp_path / "real"), "--regions", str(short)], capsys)
    assert rc == 1
    assert f"{acronym['faces'] - 1} entries but the mesh has {acronym['faces']} faces" in err
    assert not (tmp_path / "real" / f"{CLASS_ID}_{SCALE}").exists()

    names = tmp_path / "names.npy"
    np.save(names, np.array(["lid"] * acronym["faces"]))
    rc, _, err = run(["--grasps", str(acronym["h5"]), "--mesh-root", str(acronym["root"]),
                      "--out", str(tmp_path / "real"), "--regions", str(names)], capsys)
    assert rc == 1 and "unknown region name(s) lid" in err


def test_bad_arguments_are_refused_before_any_work(acronym, tmp_path, capsys):
    common = ["--mesh-root", str(acronym["root"]), "--out", str(tmp_path / "real")]
    two = tmp_path / "two"
    two.mkdir()
    write_acronym(two / "Mug_a_1.h5")
    write_acronym(two / "Mug_b_1.h5")
    cases = [
        (["--grasps", str(two), "--regions", str(acronym["regions"])], "labels one mesh"),
        (["--grasps", str(acronym["h5"]), "--regions", str(tmp_path / "x.pkl")], "does not exist"),
        (["--grasps", str(acronym["h5"]), "--shape-id", "1"], "--shape-id"),
        (["--grasps", str(tmp_path / "nothing")], "does not exist"),
    ]
    for args, words in cases:
        rc, _, err = run(args + common, capsys)
        assert rc == 2 and words in err, (args, err)
    assert not (tmp_path / "real").exists()
    with pytest.raises(ImportFailure, match="is not a folder"):
        ImportConfig(mesh_root=tmp_path / "nowhere", out=tmp_path)


def test_a_folder_of_regions_labels_the_files_it_names(acronym, tmp_path, capsys):
    grasps = tmp_path / "grasps"
    grasps.mkdir()
    mesh = (acronym["root"] / "meshes" / "Mug" / "0123abc.obj").read_bytes()
    (tmp_path / "meshes" / "Mug").mkdir(parents=True)
    for stem in ("0123abc", "other"):
        (tmp_path / "meshes" / "Mug" / f"{stem}.obj").write_bytes(mesh)
    write_acronym(grasps / "Mug_0123abc_1.h5")  # labelled by its mesh's stem
    write_acronym(grasps / "Mug_other_1.h5", object_file="meshes/Mug/other.obj")  # body
    regions = tmp_path / "regions"
    regions.mkdir()
    np.save(regions / "0123abc.npy", np.load(acronym["regions"]))
    np.save(regions / "Mug_other_1.npy.bak", np.zeros(3))  # not a match
    rc, out, _ = run(["--grasps", str(grasps), "--mesh-root", str(tmp_path),
                      "--out", str(tmp_path / "real"), "--regions", str(regions)], capsys)
    assert rc == 0 and "2 imported" in out
    rows = {r["object"]: r for r in map(json.loads, (tmp_path / "real" / "import_log.jsonl")
                                        .read_text().splitlines())}
    assert rows["Mug_0123abc_1"]["regions_from"] == "npy"
    assert rows["Mug_0123abc_1"]["regions"]["handle"] == acronym["n_handle"]
    assert rows["Mug_other_1"]["regions_from"] == "body"
