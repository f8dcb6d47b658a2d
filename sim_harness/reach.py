"""What the Panda reaches: labelled grasp poses for the service's reachability model
(``model.reach``, the request's ``reach``).

A sample is a grasp-centre pose in the arm's base frame and whether the harness's arm
(:class:`~sim_harness.panda.PandaArm`, its ``ControlConfig``) reaches the whole motion:
the pre-grasp, the straight approach and the straight lift, inside the joint limits and
within the IK tolerances, the grasp or its 180° twin about the approach (``reachable``,
what the shipped model learns); and whether it does so with the arm and the open hand
clear of the table it is mounted on, at the pre-grasp and along the approach (``ok``;
the harness's table, its top level with the base, from 0.15 m in front of it). No
object is in the scene: the service checks the hand against the cloud.

Positions are drawn uniformly in a box in front of the base (:data:`BOX`, or a region of
:data:`REGIONS`: ``workspace`` is where the harness's objects put the planner's grasps,
for samples dense where the model's boundary matters); approaches
uniformly over the directions the planner can return (at most ``MAX_UPWARD`` upward,
the refinement's ``max_upward``), with a uniform turn about the approach. Samples come
in chunks of :data:`CHUNK`, each a pure function of ``(seed, chunk)``, one ``.npz`` file
per chunk: a run that stops resumes where it left off.

    igsf-harness reach-samples --out data/reach --samples 60000 --workers 2
    igsf-harness reach-samples --out data/reach_ws --samples 30000 --region workspace \
        --seed 1 --workers 2
    python -m model.reach train --data data/reach data/reach_ws \
        --out model/weights/reach_panda.safetensors

pybullet is imported where a scene is made (STYLE §6).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .scene import ROBOT_BASE

#: Grasp centres, base frame (m): x forward, y left, z up from the base's mounting plane.
BOX = ((0.2, 0.9), (-0.45, 0.45), (-0.05, 0.45))
#: Largest upward component of a sampled approach (the refinement's ``max_upward``).
MAX_UPWARD = 0.2
CHUNK = 500
#: Where the harness's objects put grasp centres, base frame (m): its placements' returned
#: grasps lie in x 0.40-0.67, y -0.19-0.19, z 0.03-0.27 (1st-99th percentile, 24,754
#: grasps of a test-protocol run), widened by a few centimetres.
WORKSPACE = ((0.35, 0.72), (-0.25, 0.25), (0.0, 0.32))
REGIONS = {"full": BOX, "workspace": WORKSPACE}
#: The folder's record of what its chunks were drawn from (a resume must match it).
META = "samples.json"


def sample_poses(n: int, rng: np.random.Generator, box=BOX) -> np.ndarray:
    """``(n, 4, 4)`` grasp-centre poses in the base frame (see the module doc)."""
    z = np.zeros((0, 3))
    while len(z) < n:  # uniform directions, those pointing up by more than MAX_UPWARD out
        d = rng.normal(size=(2 * n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        z = np.concatenate([z, d[d[:, 2] <= MAX_UPWARD]])
    z = z[:n]
    helper = np.where(np.abs(z[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    x0 = np.cross(helper, z)
    x0 /= np.linalg.norm(x0, axis=1, keepdims=True)
    y0 = np.cross(z, x0)
    a = rng.uniform(0.0, 2.0 * np.pi, size=(n, 1))
    x = np.cos(a) * x0 + np.sin(a) * y0
    y = np.cross(z, x)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2] = x, y, z
    T[:, :3, 3] = np.stack([rng.uniform(*box[i], size=n) for i in range(3)], axis=1)
    return T


def label_chunk(args: tuple) -> dict:
    """One chunk ``(seed, chunk, n[, box])``: poses (base frame), ``reachable`` and ``ok``."""
    seed, chunk, n = args[:3]
    box = args[3] if len(args) > 3 else BOX
    from .panda import PandaArm
    from .scene import Scene, SceneConfig

    rng = np.random.default_rng([seed, chunk])
    poses = sample_poses(n, rng, box)
    base = np.eye(4)
    base[:3, 3] = ROBOT_BASE
    sc = Scene(SceneConfig())
    try:
        sc.reset()
        arm = PandaArm(sc)
        checks = [arm.check(base @ T, full=True) for T in poses]
    finally:
        sc.close()
    return {"poses": poses.astype(np.float32),
            "reachable": np.array([bool(c.reachable) for c in checks]),
            "ok": np.array([bool(c.ok) for c in checks])}


def generate(out: Path, samples: int, seed: int = 0, workers: int = 1,
             progress: bool = True, region: str = "full") -> Path:
    """Label ``samples`` poses of ``region`` (:data:`REGIONS`) into
    ``out/chunk_XXXXX.npz`` (missing chunks only). A folder begun with another seed or
    region raises ``ValueError``: its chunks would not be one sample."""
    if region not in REGIONS:
        raise ValueError(f"region must be one of {', '.join(REGIONS)}, got {region!r}")
    box = REGIONS[region]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"seed": int(seed), "region": region, "box": [list(b) for b in box]}
    if (out / META).is_file():
        had = json.loads((out / META).read_text())
        if had != meta:
            raise ValueError(f"{out} holds reach samples of {had}; this run asks for {meta}: "
                             "use another folder")
    elif any(out.glob("chunk_*.npz")) and region != "full":
        raise ValueError(f"{out} holds reach samples of the full box; use another folder")
    (out / META).write_text(json.dumps(meta) + "\n")
    n_chunks = -(-samples // CHUNK)
    todo = [(seed, k, CHUNK, box) for k in range(n_chunks)
            if not (out / f"chunk_{k:05d}.npz").exists()]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_chunks, initial=n_chunks - len(todo), unit="chunk",
                   desc="reach samples")

    def save(args, res):
        np.savez(out / f"chunk_{args[1]:05d}.npz", **res)
        if bar is not None:
            bar.update(1)

    if workers <= 1:
        for args in todo:
            save(args, label_chunk(args))
    else:
        from multiprocessing import get_context

        with get_context("spawn").Pool(workers) as pool:
            for args, res in zip(todo, pool.imap(label_chunk, todo), strict=True):
                save(args, res)
    if bar is not None:
        bar.close()
    return out

