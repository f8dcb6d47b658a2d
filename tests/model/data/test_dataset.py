import shutil

import numpy as np
import pytest
import torch
import trimesh

from model.data.acronym import write_acronym_h5
from model.data.dataset import (
    CONTACT_RADIUS,
    SET_RADIUS,
    TARGET_SET,
    TARGETS_FILE,
    Augmentation,
    GraspViewDataset,
    assign_targets,
)
from model.data.mesh import LabelledObject
from model.data.regions import REGION_INDEX
from model.data.sampling import farthest_point_sampling, random_sampling
from model.data.views import render_views, save_views
from model.geometry import centre_to_base, grasp_frame, quat_to_matrix

R, H = 0.035, 0.1
N = 512
K = TARGET_SET


def mug() -> LabelledObject:
    """A cylinder (body, base at the bottom, rim on top) with a box handle."""
    body = trimesh.creation.cylinder(radius=R, height=H, sections=48)
    body.apply_translation([0, 0, H / 2])
    n = body.face_normals
    lab = np.full(len(body.faces), REGION_INDEX["body"])
    lab[n[:, 2] < -0.9] = REGION_INDEX["base"]
    lab[n[:, 2] > 0.9] = REGION_INDEX["rim"]
    handle = trimesh.creation.box([0.03, 0.012, 0.06])
    handle.apply_translation([R + 0.013, 0, 0.05])
    mesh = trimesh.util.concatenate([body, handle])
    lab = np.concatenate([lab, np.full(len(handle.faces), REGION_INDEX["handle"])])
    return LabelledObject("mug_0000", "mug", 0, mesh, lab, mass=0.3, friction=0.5)


def body_grasps(m, rng):
    """Grasp-centre poses across the cylinder (side grasps through the axis), their
    finger contacts and 0/1 outcomes (stable on the upper half only)."""
    phi = rng.uniform(0, 2 * np.pi, m)
    zc = rng.uniform(0.005, H - 0.005, m)
    approach = -np.stack([np.cos(phi), np.sin(phi), 0 * phi], 1)
    closing = np.stack([-np.sin(phi), np.cos(phi), 0 * phi], 1)
    t = np.tile(np.eye(4), (m, 1, 1))
    t[:, :3, :3] = grasp_frame(approach, closing)
    t[:, :3, 3] = np.stack([0 * phi, 0 * phi, zc], 1)
    x = t[:, :3, 0]
    contacts = np.stack([t[:, :3, 3] + R * x, t[:, :3, 3] - R * x], 1)
    ok = (zc > H / 2).astype(int)
    return t, contacts, ok


def touched_of(m):
    """Per-finger touched regions that name their grasp: ``[i % 5, (i // 5) % 5]``, with
    every seventh grasp's finger 1 touching nothing."""
    i = np.arange(m)
    t = np.stack([i % 5, (i // 5) % 5], 1)
    t[i % 7 == 0, 1] = -1
    return t.astype(np.int8)


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("objects")
    rng = np.random.default_rng(0)
    for k, with_contacts in enumerate((True, False)):
        obj = mug()
        obj.name = f"mug_{k:04d}"
        folder = obj.save(root / obj.name)
        save_views(folder, render_views(obj, 3, seed=k))
        centres, contacts, ok = body_grasps(300, rng)
        extras = {"contacts": contacts, "widths": np.full(300, 2 * R),
                  "touched_regions": touched_of(300)} if with_contacts else None
        write_acronym_h5(folder / "grasps.h5", centre_to_base(centres), ok, object_file=obj.name,
                         mass=obj.mass, friction=obj.friction, extras=extras)
    (root / "not_an_object").mkdir()
    return root


@pytest.fixture(scope="module")
def plain(data_root):
    return GraspViewDataset(data_root, N, progress=False)


def stable_centres(folder):
    from model.data.acronym import read_acronym_h5

    gs = read_acronym_h5(folder / "grasps.h5")
    return gs.centres[gs.success]


def test_items_have_the_documented_shapes(plain):
    assert len(plain) == 6  # two objects, three views each
    item = plain[0]
    spec = {
        "points": ((N, 3), torch.float32), "centroid": ((3,), torch.float32),
        "rotation": ((3, 3), torch.float32), "regions": ((N,), torch.int64),
        "grasp_pos": ((N,), torch.float32), "grasp_neg": ((N,), torch.float32),
        "grasp_mask": ((N,), torch.float32), "grasp_offset": ((N, 3), torch.float32),
        "grasp_quat": ((N, 4), torch.float32), "grasp_width": ((N,), torch.float32),
        "grasp_set_valid": ((N, K), torch.float32),
        "grasp_set_offset": ((N, K, 3), torch.float32),
        "grasp_set_quat": ((N, K, 4), torch.float32),
        "grasp_set_width": ((N, K), torch.float32),
        "grasp_touched": ((N, 2), torch.int64), "grasp_touched_valid": ((N,), torch.float32),
        "indices": ((N,), torch.int64), "object_index": ((), torch.int64),
        "view_index": ((), torch.int64),
    }
    assert set(item) == set(spec)
    for key, (shape, dtype) in spec.items():
        assert tuple(item[key].shape) == shape and item[key].dtype == dtype, key
    batch = torch.utils.data.default_collate([plain[0], plain[1]])
    assert batch["points"].shape == (2, N, 3)


def test_points_are_centred_and_targets_point_at_grasp_centres(plain, data_root):
    for i in range(len(plain)):
        item = plain[i]
        p = item["points"].double().numpy()
        np.testing.assert_allclose(p.mean(0), 0.0, atol=1e-6)
        np.testing.assert_array_equal(item["rotation"].numpy(), np.eye(3, dtype=np.float32))
        pos = item["grasp_pos"].numpy() > 0
        neg = item["grasp_neg"].numpy() > 0
        assert pos.mean() > 0.05, "too few positives to train on"
        assert not np.any(pos & neg)
        np.testing.assert_array_equal(item["grasp_mask"].numpy() > 0, pos | neg)
        folder = plain.folders[int(item["object_index"])]
        centres = stable_centres(folder)
        # point + offset (back in the object frame) is a stable grasp's centre ...
        target = p[pos] + item["grasp_offset"].double().numpy()[pos] + item["centroid"].numpy()
        d = np.linalg.norm(target[:, None] - centres[None, :, :3, 3], axis=2)
        assert d.min(axis=1).max() < 1e-5
        # ... with that grasp's rotation, as a canonical unit quaternion
        q = item["grasp_quat"].double().numpy()
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
        assert np.all(q[:, 0] >= 0)
        j = d.argmin(axis=1)
        np.testing.assert_allclose(quat_to_matrix(q[pos]), centres[j, :3, :3], atol=1e-5)
        # mug_0001's contacts come from its 48-gon mesh: chords slightly under 2R
        np.testing.assert_allclose(item["grasp_width"].numpy()[pos], 2 * R, atol=3e-4)
        np.testing.assert_array_equal(item["grasp_offset"].numpy()[~pos], 0.0)
        # the grasp set: slot 0 is the single grasp; every member is a stable grasp moved so
        # that its contact nearest the point lands on the point
        sv = item["grasp_set_valid"].numpy() > 0
        np.testing.assert_array_equal(sv[:, 0], pos)
        assert not sv[~pos].any()
        np.testing.assert_allclose(item["grasp_set_quat"].numpy()[pos, 0],
                                   item["grasp_quat"].numpy()[pos], atol=1e-6)
        moved = (p[:, None] + item["grasp_set_offset"].double().numpy()
                 + item["centroid"].numpy())[sv]
        dm = np.linalg.norm(moved[:, None] - centres[None, :, :3, 3], axis=2)
        assert dm.min(axis=1).max() <= SET_RADIUS + 1e-3
        slot0 = (p + item["grasp_set_offset"].double().numpy()[:, 0] + item["centroid"].numpy())
        d0 = np.linalg.norm(slot0[pos][:, None] - centres[None, :, :3, 3], axis=2)
        assert d0.min(axis=1).max() <= CONTACT_RADIUS + 1e-3
        rq = quat_to_matrix(item["grasp_set_quat"].double().numpy()[sv])
        err = np.abs(rq[:, None] - centres[None, :, :3, :3]).reshape(len(rq), len(centres), -1)
        assert err.max(axis=2).min(axis=1).max() < 1e-5  # each member is one of the grasps


@pytest.mark.parametrize("augment", [False, True])
def test_touched_regions_are_those_of_the_positives_grasp(data_root, augment):
    from model.data.acronym import read_acronym_h5

    ds = GraspViewDataset(data_root, N, augment=augment, progress=False)
    for i in range(len(ds)):
        item = ds[i]
        folder = ds.folders[int(item["object_index"])]
        pos = item["grasp_pos"].numpy() > 0
        valid = item["grasp_touched_valid"].numpy() > 0
        touched = item["grasp_touched"].numpy()
        assert not valid[~pos].any() and (touched[~pos] == -1).all()
        gs = read_acronym_h5(folder / "grasps.h5")
        if gs.touched_regions is None:  # mug_0001's file predates touched regions
            assert not valid.any() and (touched == -1).all()
            continue
        assert valid[pos].all()
        # the touched regions of the grasp whose centre the positive points at
        rot = item["rotation"].double().numpy()
        p = item["points"].double().numpy()
        centre = (p[pos] + item["grasp_offset"].double().numpy()[pos]) @ rot + item[
            "centroid"].numpy()
        r = rot.T @ quat_to_matrix(item["grasp_quat"].double().numpy()[pos])
        stable = np.nonzero(gs.success)[0]
        g = gs.centres[stable]
        d = (np.linalg.norm(centre[:, None] - g[None, :, :3, 3], axis=2)
             + np.abs(r[:, None] - g[None, :, :3, :3]).reshape(len(r), len(g), -1).max(2))
        j = stable[d.argmin(axis=1)]
        assert d.min(axis=1).max() < 1e-4
        np.testing.assert_array_equal(touched[pos], touched_of(len(gs))[j])


def test_positives_sit_on_contacts_of_stable_grasps(plain):
    # stable grasps hold the upper half of the body: positives there, verified negatives
    # only below (their contacts are all failed grasps)
    item = plain[1]
    z = (item["points"] + item["centroid"]).numpy()[:, 2]
    pos, neg = item["grasp_pos"].numpy() > 0, item["grasp_neg"].numpy() > 0
    assert z[pos].min() > H / 2 - 0.006 and z[neg].max() < H / 2 + 0.006
    assert neg.sum() > 0
    regions = item["regions"].numpy()
    assert np.all(np.isin(regions[pos], [REGION_INDEX["body"], REGION_INDEX["rim"]]))


def test_assign_targets_takes_the_nearest_stable_contact():
    points = np.array([[0, 0, 0], [0.1, 0, 0], [0.2, 0, 0], [0.5, 0, 0.0]])
    contacts = np.array([
        [[0.003, 0, 0], [0.3, 0, 0]],      # stable, near point 0
        [[0.001, 0, 0], [0.101, 0, 0]],    # stable, nearer point 0 and near point 1
        [[0.2, 0.002, 0], [np.nan] * 3],   # failed, near point 2
    ])
    grasp, neg, gset, _ = assign_targets(points, contacts, np.array([True, True, False]), 0.005,
                                      set_size=3)
    np.testing.assert_array_equal(grasp, [1, 1, -1, -1])
    np.testing.assert_array_equal(neg, [False, False, True, False])
    # the set: every stable grasp touching the point, nearest first, once, -1 padded
    np.testing.assert_array_equal(gset, [[1, 0, -1], [1, -1, -1], [-1] * 3, [-1] * 3])


def test_assign_targets_set_reaches_further_than_the_positives():
    # a stable contact 1 cm away joins a positive's set but makes no point positive
    points = np.array([[0, 0, 0], [0.3, 0, 0]])
    contacts = np.array([[[0.001, 0, 0], [0.05, 0, 0]],     # at point 0
                         [[0.0, 0.01, 0], [0.0, 0.06, 0]],   # 1 cm from point 0
                         [[0.3, 0.01, 0], [0.3, 0.06, 0]]])  # 1 cm from point 1 only
    grasp, _, gset, finger = assign_targets(points, contacts, np.ones(3, bool), 0.005, set_size=3,
                                    set_radius=0.015)
    np.testing.assert_array_equal(grasp, [0, -1])
    np.testing.assert_array_equal(gset, [[0, 1, -1], [-1, -1, -1]])
    np.testing.assert_array_equal(finger[0, :2], [0, 0])  # the nearer contact of each
    _, _, narrow, _ = assign_targets(points, contacts, np.ones(3, bool), 0.005, set_size=3,
                                  set_radius=0.005)
    np.testing.assert_array_equal(narrow, [[0, -1, -1], [-1, -1, -1]])


def test_assign_targets_set_lists_each_grasp_once_and_caps_its_size():
    # five stable grasps touch the origin, each with both contacts within the radius
    contacts = np.array([[[0.0005 * i, 0, 0], [0, 0.0005 * i + 0.001, 0]] for i in range(1, 6)])
    grasp, _, gset, finger = assign_targets(np.zeros((1, 3)), contacts, np.ones(5, bool), 0.005,
                                    set_size=4)
    np.testing.assert_array_equal(gset, [[0, 1, 2, 3]])
    assert grasp[0] == 0


def test_targets_are_cached_and_rebuilt_when_stale(data_root, tmp_path):
    folder = tmp_path / "mug_0000"
    shutil.copytree(data_root / "mug_0000", folder)
    (folder / TARGETS_FILE).unlink()
    first = GraspViewDataset(folder, N, progress=False)
    path = folder / TARGETS_FILE
    assert path.is_file()
    before = path.stat().st_mtime_ns
    GraspViewDataset(folder, N, progress=False)
    assert path.stat().st_mtime_ns == before
    GraspViewDataset(folder, N, contact_radius=0.008, progress=False)
    assert path.stat().st_mtime_ns != before
    # the first dataset notices the cache now holds another radius and rebuilds it
    wider = GraspViewDataset(folder, N, contact_radius=0.008, progress=False)[0]
    assert first[0]["grasp_pos"].sum() < wider["grasp_pos"].sum()


def test_two_writers_of_one_folders_targets_both_finish(data_root, tmp_path, monkeypatch):
    """Another process building the same cache while this one writes (two evaluations
    started together): each writes a file of its own and replaces the cache with it."""
    from model.data import dataset

    folder = tmp_path / "mug_0000"
    shutil.copytree(data_root / "mug_0000", folder)
    (folder / TARGETS_FILE).unlink()
    real = dataset.os.replace
    calls = []

    def replace_after_the_other(src, dst):
        if not calls:  # the other writer runs to its end first
            calls.append(src)
            dataset.build_targets(folder)
        real(src, dst)

    monkeypatch.setattr(dataset.os, "replace", replace_after_the_other)
    path = dataset.build_targets(folder)
    monkeypatch.setattr(dataset.os, "replace", real)
    assert path.is_file() and calls
    assert sorted(p.name for p in folder.iterdir() if p.name.startswith(TARGETS_FILE)) == [
        TARGETS_FILE]
    assert len(GraspViewDataset(folder, N, progress=False)) > 0


def test_names_select_a_split(data_root):
    ds = GraspViewDataset(data_root, N, names=["mug_0001"], progress=False)
    assert len(ds) == 3 and ds.folders[0].name == "mug_0001"
    with pytest.raises(ValueError, match="views.npz"):
        GraspViewDataset(data_root, N, names=["nothing"], progress=False)


def test_augmentation_turns_targets_with_the_points(data_root):
    # every view has fewer than 5000 points, so the reference items hold all of them
    plain = GraspViewDataset(data_root, 5000, progress=False)
    aug = GraspViewDataset(data_root, N, augment=Augmentation(dropout=0.0, noise_std=0.0,
                                                              tilt_deg=10.0),
                           seed=3, contact_radius=plain.contact_radius, progress=False)
    for i in (0, 4):
        a = aug[i]
        rot = a["rotation"].double().numpy()
        assert not np.allclose(rot, np.eye(3))
        np.testing.assert_allclose(a["points"].double().numpy().mean(0), 0.0, atol=1e-6)
        # rotate back and compare with the unaugmented targets of the same view points
        ref = plain[i]
        ref_by_index = {int(k): n for n, k in enumerate(ref["indices"])}
        shared = [(n, ref_by_index[int(k)]) for n, k in enumerate(a["indices"])
                  if int(k) in ref_by_index]
        assert len(shared) == N
        ia, ir = np.array(shared).T
        p_obj = a["points"].double().numpy() @ rot + a["centroid"].double().numpy()
        p_ref = ref["points"].double().numpy() + ref["centroid"].double().numpy()
        np.testing.assert_allclose(p_obj[ia], p_ref[ir], atol=1e-5)
        off_obj = a["grasp_offset"].double().numpy() @ rot
        np.testing.assert_allclose(off_obj[ia], ref["grasp_offset"].double().numpy()[ir],
                                   atol=1e-5)
        for key in ("grasp_pos", "grasp_neg", "grasp_width", "regions"):
            np.testing.assert_array_equal(a[key].numpy()[ia], ref[key].numpy()[ir])
        pos = a["grasp_pos"].numpy()[ia] > 0
        qa = a["grasp_quat"].double().numpy()[ia][pos]
        assert np.all(qa[:, 0] >= 0)
        np.testing.assert_allclose(rot.T @ quat_to_matrix(qa),
                                   quat_to_matrix(ref["grasp_quat"].double().numpy()[ir][pos]),
                                   atol=1e-5)


def test_augmentation_is_deterministic_for_a_seed(data_root):
    kw = dict(augment=True, progress=False)
    a = GraspViewDataset(data_root, N, seed=5, **kw)
    b = GraspViewDataset(data_root, N, seed=5, **kw)
    x, y = a[2], b[2]
    for key in x:
        torch.testing.assert_close(x[key], y[key])
    assert x["points"].abs().max() < 0.2
    b.set_epoch(1)
    assert not torch.equal(b[2]["points"], x["points"])
    c = GraspViewDataset(data_root, N, seed=6, **kw)
    assert not torch.equal(c[2]["points"], x["points"])


def test_few_points_are_padded_by_repetition(data_root):
    ds = GraspViewDataset(data_root, 5000, progress=False)
    item = ds[0]
    idx = item["indices"].numpy()
    assert len(idx) == 5000 and len(np.unique(idx)) < 5000


def test_farthest_point_sampling_spreads_points():
    rng = np.random.default_rng(0)
    pts = rng.uniform(size=(2000, 3))
    idx = farthest_point_sampling(pts, 64, start=7)
    assert idx[0] == 7 and len(np.unique(idx)) == 64 and idx.dtype == np.int64
    np.testing.assert_array_equal(idx, farthest_point_sampling(pts, 64, start=7))

    def min_gap(p):
        d = np.linalg.norm(p[:, None] - p[None], axis=2)
        return d[np.triu_indices(len(p), 1)].min()

    assert min_gap(pts[idx]) > 2 * min_gap(pts[rng.choice(2000, 64, replace=False)])
    # each pick is the point farthest from the previous picks
    d = np.linalg.norm(pts[:, None] - pts[idx[:10]][None], axis=2).min(axis=1)
    assert np.isclose(d.max(), np.linalg.norm(pts[idx[10]] - pts[idx[:10]], axis=1).min())
    batch = farthest_point_sampling(np.stack([pts, pts[::-1]]), 32)
    np.testing.assert_array_equal(batch[1], farthest_point_sampling(pts[::-1], 32))
    # fewer points than asked for: every point once, in FPS order, then repeated
    order = farthest_point_sampling(pts[:3], 3)
    np.testing.assert_array_equal(farthest_point_sampling(pts[:3], 7), [*order, *order, order[0]])


def test_random_sampling_pads():
    rng = np.random.default_rng(0)
    assert len(np.unique(random_sampling(100, 50, rng))) == 50
    idx = random_sampling(10, 25, rng)
    assert len(idx) == 25 and set(idx.tolist()) == set(range(10))
