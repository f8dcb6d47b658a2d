"""``igsf-harness``: run the simulation protocol against the service, and report.

    igsf-harness run --server http://127.0.0.1:8000 --method igsf --out results/igsf
    igsf-harness run --spawn-server --server-env IGSF_RANDOM_INIT=compact \\
        --server-env IGSF_GRPC_PORT=0 --method igsf --trials 1 --out results/smoke
    igsf-harness run --server URL --method task_agnostic --workers 2 --out results/ta
    igsf-harness run --server URL --objects my_scans/ --tasks pour,handover --mode floating ...
    igsf-harness run --server URL --clutter 5 --out results/clutter    # 2-5 objects per scene
    igsf-harness run --server URL --approach-cone 60 --run-name igsf_cone --out results/cone
    igsf-harness run --server URL --ray auto --objects /shared/test --out /shared/igsf
    igsf-harness run --spawn-server --ray auto ...    # one service per Ray node (docs/ray.md)
    igsf-harness run --server URL --reach panda --run-name igsf_reach --out results/reach
    igsf-harness report results/igsf results/clutter results/ta --out reports/
    igsf-harness reach-samples --out data/reach --samples 60000 --workers 2

``run`` is resumable: run the same command again and finished trials are skipped.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from contract.schemas import REACH_ROBOTS
from model.data.ray_backend import add_ray_argument, need_ray

from .clutter import CLOUD_FRAMES, PREGRASP_MODES
from .methods import METHODS
from .reach import REGIONS


def _csv(s: str) -> list[str]:
    return [x.strip() for x in s.split(",") if x.strip()]


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="igsf-harness", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)

    r = sub.add_parser("run", help="run trials of one method and append them to OUT/trials.jsonl")
    srv = r.add_mutually_exclusive_group(required=True)
    srv.add_argument("--server", help="the service's base URL, e.g. http://127.0.0.1:8000")
    srv.add_argument(
        "--spawn-server",
        action="store_true",
        help="start the service in a subprocess for this run and stop it after (with "
        "--ray: one on every node, which that node's trials use)",
    )
    r.add_argument(
        "--server-cmd",
        default=None,
        help="command for --spawn-server; {python} {host} {port} are filled in "
        "(default: uvicorn on service.app:create_app)",
    )
    r.add_argument(
        "--server-env",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="environment for the spawned service, e.g. IGSF_RANDOM_INIT=compact",
    )
    r.add_argument("--api-key", default=None)
    r.add_argument(
        "--objects",
        nargs="*",
        default=None,
        help="object folders or folders of them (default: the 50 test objects, "
        "generated into --cache if missing)",
    )
    r.add_argument(
        "--cache",
        type=Path,
        default=None,
        help="folder of the test objects (default: $IGSF_TEST_OBJECTS or data/test); "
        "missing ones are generated there",
    )
    r.add_argument("--count", type=int, default=None, help="only the first N test objects")
    r.add_argument(
        "--tasks",
        type=_csv,
        default=None,
        help="comma-separated tasks (default: pour,handover,drink,lift,grasp)",
    )
    r.add_argument("--trials", type=int, default=10, help="trials per object-task pair")
    r.add_argument(
        "--method", default="igsf", help=f"{', '.join(METHODS)}, or the name of any hosted model"
    )
    r.add_argument(
        "--run-name",
        default=None,
        help="report the trials under this name instead of the method's (e.g. one method "
        "against services with different --server-env settings; same seeds, so the report "
        "pairs them)",
    )
    r.add_argument("--model", default=None, help="override the method's hosted model")
    r.add_argument("--planner-mode", default=None, help="override the method's planner mode")
    r.add_argument("--no-refine", action="store_true", help="send refine=false")
    r.add_argument(
        "--mode",
        choices=("arm", "floating"),
        default="arm",
        help="the Panda arm (the protocol) or the floating hand (quick runs)",
    )
    r.add_argument(
        "--gripper",
        default="panda",
        help="the gripper the service plans for and the floating hand is built from: panda "
        "(default), robotiq_2f85, or one of --gripper-file (--mode floating for any but "
        "panda; docs/design.md §2.1)",
    )
    r.add_argument(
        "--gripper-file",
        default=None,
        help="a JSON file of gripper descriptions (the service must host the same file: "
        "IGSF_GRIPPERS)",
    )
    r.add_argument("--workers", type=int, default=1, help="parallel trial processes")
    add_ray_argument(r, "the trials")
    r.add_argument("--num-grasps", type=int, default=10, help="grasps asked for per trial")
    r.add_argument("--seed", type=int, default=0, help="base seed of every trial seed")
    r.add_argument("--depth-noise", type=float, default=0.001, help="depth noise std (m)")
    r.add_argument("--image", default="640x480", help="camera resolution WxH")
    r.add_argument("--hfov", type=float, default=60.0, help="horizontal field of view (deg)")
    r.add_argument("--grip-force", type=float, default=40.0, help="N per finger")
    r.add_argument(
        "--ik-restarts",
        type=int,
        default=0,
        metavar="N",
        help="IK starts for the pre-grasp beyond the five fixed ones, drawn within the "
        "joint limits (the same draw every time; default 0, the protocol's)",
    )
    r.add_argument(
        "--cloud-points",
        type=int,
        default=2048,
        help="points of each trial's cloud saved under OUT/clouds (0: none)",
    )
    r.add_argument(
        "--ontology", default=None, help="task ontology JSON (default: model/ontology.json)"
    )
    r.add_argument(
        "--clutter",
        default=None,
        metavar="K|LOW-HIGH",
        help="clutter trials: 2 to K (or LOW to HIGH) objects per scene, the trial's object "
        "the target and its neighbours drawn from the run's other objects; the whole scene "
        "goes to the service in the camera frame with the target's mask (reported as "
        "METHOD+clutter)",
    )
    r.add_argument(
        "--no-up-share",
        type=float,
        default=0.2,
        help="with --clutter: share of trials sent without `up`, so the service estimates "
        "it from the table (default 0.2)",
    )
    r.add_argument(
        "--cloud-frame",
        choices=CLOUD_FRAMES,
        default="world",
        help="how a single-object trial sends its cloud: world (the object's points, z up; "
        "the protocol's), camera (the same points in the camera's optical frame, with up) "
        "or scene (the whole render in the camera's optical frame, with up and the object "
        "as target); clutter trials always send the scene",
    )
    r.add_argument(
        "--approach-cone",
        type=float,
        default=None,
        metavar="DEG",
        help="send approach = {direction: from the robot base toward the object, tilted "
        "down by --approach-tilt, max_angle_deg: DEG} (default: no cone)",
    )
    r.add_argument(
        "--approach-tilt",
        type=float,
        default=90.0,
        metavar="DEG",
        help="downward tilt of the cone's axis from the horizontal (default 90: straight "
        "down, which measured best; less tilts it toward the robot's side)",
    )
    r.add_argument(
        "--reach",
        choices=REACH_ROBOTS,
        default=None,
        help="send reach = {robot, base: the arm's base pose in the cloud's frame}: only "
        "grasps the service's model of that arm reaches (default: not sent)",
    )
    r.add_argument(
        "--pregrasp",
        choices=PREGRASP_MODES,
        default="service",
        help="how far the hand opens before the approach: service (each grasp's `opening` "
        "from the answer, else fully; the default) or full (always fully, as every "
        "run before the answer had an opening)",
    )
    r.add_argument("--limit", type=int, default=None, help="run at most N trials (smoke tests)")
    r.add_argument("--out", type=Path, required=True, help="result folder")
    r.add_argument(
        "--mcap",
        type=Path,
        default=None,
        metavar="DIR",
        help="also write one MCAP file per trial into DIR (its cloud, the affordance map, "
        "the returned grasps and hand outlines, the trial's row as JSON; Foxglove opens "
        "them); needs the ros extra",
    )
    r.add_argument("--report", action="store_true", help="write OUT/report after the run")
    r.add_argument("--no-progress", action="store_true")

    s = sub.add_parser("reach-samples", help="grasp poses labelled with whether the arm reaches "
                       "them, for the service's reachability model (python -m model.reach)")
    s.add_argument("--out", type=Path, required=True, help="folder of chunk_*.npz (resumable)")
    s.add_argument("--samples", type=int, default=60000)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--region", choices=tuple(REGIONS), default="full",
                   help="where grasp centres are drawn: the full box in front of the base, or "
                   "the workspace the harness's objects put grasps in (denser samples where "
                   "the model's boundary matters)")
    s.add_argument("--workers", type=int, default=1)
    s.add_argument("--no-progress", action="store_true")

    a = sub.add_parser("answers", help="execute every answer of a run's trials on its own "
                       "(the rows model.crop_training --harness learns from; resumable)")
    a.add_argument("run", type=Path, help="a run folder (its trials.jsonl and config.json)")
    a.add_argument("--out", type=Path, default=None,
                   help="answers file (default RUN/answers.jsonl; resumes into it)")
    a.add_argument("--trials", default="0",
                   help="trial indices to replay, comma-separated, or 'all' (default 0)")
    a.add_argument("--limit", type=int, default=None, help="at most this many new trials")
    a.add_argument("--workers", type=int, default=1)
    a.add_argument("--table", action="store_true",
                   help="print the answers file's table (protocol against best of the "
                   "answers) and stop")
    a.add_argument("--no-progress", action="store_true")

    p = sub.add_parser("report", help="tables, tests and plots from result folders")
    p.add_argument(
        "folders",
        nargs="+",
        help="result folders; NAME=FOLDER reports a folder's trials under NAME (an earlier "
        "run of the same method beside the new one, paired by seed)",
    )
    p.add_argument("--out", type=Path, default=Path("reports"))
    p.add_argument("--no-figures", action="store_true")
    p.add_argument(
        "--ceiling",
        type=Path,
        default=None,
        help="a label ceiling (the JSON of igsf-data ceiling, e.g. reports/label_ceiling.json): "
        "also report GSR and TA without the object-task pairs its labels rule out",
    )
    return ap


def _env(pairs: list[str]) -> dict:
    env = {}
    for kv in pairs:
        if "=" not in kv:
            raise SystemExit(f"igsf-harness: --server-env wants KEY=VALUE, got {kv!r}")
        k, v = kv.split("=", 1)
        env[k] = v
    return env


def cmd_run(args) -> int:
    from .camera import CameraConfig
    from .clutter import ApproachCone, ClutterConfig, parse_clutter
    from .methods import resolve
    from .objects import prepare, resolve_object_folders, test_object_folders
    from .panda import ControlConfig
    from .runner import (
        DEFAULT_SERVER_CMD,
        DEFAULT_TASKS,
        NodeServers,
        RunConfig,
        SpawnedServer,
        run,
    )
    from .scene import SceneConfig
    from .trial import TrialConfig, check_run_name

    if args.ray is not None:
        need_ray("igsf-harness")  # before the objects are made and a service started
    try:
        w, h = (int(v) for v in args.image.lower().split("x"))
    except ValueError:
        raise SystemExit(
            f"igsf-harness: --image wants WxH like 640x480, got {args.image!r}"
        ) from None
    try:
        method = resolve(
            args.method, args.model, args.planner_mode, False if args.no_refine else None
        )
        check_run_name(args.run_name)
        folders = (
            resolve_object_folders(args.objects)
            if args.objects
            else test_object_folders(args.cache, args.count, progress=not args.no_progress)
        )
        trial = TrialConfig(
            robot=args.mode,
            gripper=args.gripper,
            gripper_file=args.gripper_file,
            num_grasps=args.num_grasps,
            cloud_points=args.cloud_points,
            ontology=args.ontology,
            scene=SceneConfig(
                camera=CameraConfig(
                    width=w, height=h, hfov_deg=args.hfov, depth_noise=args.depth_noise
                )
            ),
            control=ControlConfig(grip_force=args.grip_force, ik_restarts=args.ik_restarts),
            clutter=None
            if args.clutter is None
            else ClutterConfig(objects=parse_clutter(args.clutter), no_up_share=args.no_up_share),
            approach=None
            if args.approach_cone is None
            else ApproachCone(args.approach_cone, args.approach_tilt),
            cloud_frame=args.cloud_frame,
            pregrasp=args.pregrasp,
            reach=args.reach,
        )
        if trial.clutter is not None and len(folders) < 2:
            raise ValueError("--clutter needs at least two objects (the neighbours are the "
                             "run's other objects)")
    except ValueError as e:
        raise SystemExit(f"igsf-harness: {e}") from None
    prepare(folders, workers=args.workers, progress=not args.no_progress)
    tasks = args.tasks or list(DEFAULT_TASKS)

    def go(url: str | None, node_servers: NodeServers | None = None) -> dict:
        cfg = RunConfig(
            out=args.out,
            objects=folders,
            method=method,
            tasks=tasks,
            trials=args.trials,
            server=url,
            api_key=args.api_key,
            workers=args.workers,
            seed=args.seed,
            trial=trial,
            progress=not args.no_progress,
            limit=args.limit,
            run_name=args.run_name,
            mcap=args.mcap,
            ray=args.ray,
            node_servers=node_servers,
        )
        return run(cfg)

    try:
        if args.spawn_server and args.ray is not None:
            cmd = args.server_cmd or DEFAULT_SERVER_CMD
            summary = go(None, NodeServers(cmd, _env(args.server_env)))
        elif args.spawn_server:
            args.out.mkdir(parents=True, exist_ok=True)
            t0 = time.perf_counter()
            with SpawnedServer(
                args.server_cmd or DEFAULT_SERVER_CMD,
                env=_env(args.server_env),
                log=args.out / "server.log",
            ) as srv:
                print(
                    f"service ready at {srv.url} after {time.perf_counter() - t0:.1f} s",
                    file=sys.stderr,
                )
                summary = go(srv.url)
        else:
            summary = go(args.server)
    except (ValueError, RuntimeError, TimeoutError) as e:
        raise SystemExit(f"igsf-harness: {e}") from None
    print(json.dumps(summary))
    if args.report:
        from .report import build_report

        build_report([args.out], args.out / "report")
    return 0


def cmd_report(args) -> int:
    from .report import build_report

    try:
        summary = build_report(args.folders, args.out, figures=not args.no_figures,
                               ceiling=args.ceiling)
    except (FileNotFoundError, ValueError) as e:
        raise SystemExit(f"igsf-harness: {e}") from None
    for m, s in summary.items():
        print(
            f"{m}: trials {s['trials']}, GSR {s['gsr']:.1f}%, TA {s['ta']:.1f}%, "
            f"INSIDE {s['inside']:.1f}%, kin. validity {s['kinematic_validity']:.1f}%"
        )
    print(f"wrote {args.out / 'report.md'}")
    return 0


def cmd_reach_samples(args) -> int:
    from .reach import generate

    if args.samples < 1 or args.workers < 1:
        raise SystemExit("igsf-harness: --samples and --workers must be >= 1")
    try:
        out = generate(args.out, args.samples, seed=args.seed, workers=args.workers,
                       progress=not args.no_progress, region=args.region)
    except ValueError as e:
        raise SystemExit(f"igsf-harness reach-samples: {e}") from None
    print(f"wrote {out}")
    return 0


def cmd_answers(args) -> int:
    from .answers import ANSWERS_FILE, answer_table, load_answers, run_answers

    out = args.out if args.out is not None else args.run / ANSWERS_FILE
    if args.table:
        if not out.is_file():
            raise SystemExit(f"igsf-harness answers: no answers file {out}")
        print(answer_table(load_answers(out)))
        return 0
    if args.workers < 1 or (args.limit is not None and args.limit < 0):
        raise SystemExit("igsf-harness answers: --workers must be >= 1 and --limit >= 0")
    trials = None
    if args.trials != "all":
        try:
            trials = [int(t) for t in args.trials.split(",") if t.strip()]
        except ValueError:
            raise SystemExit(f"igsf-harness answers: --trials wants indices such as 0,1 or "
                             f"'all', got {args.trials!r}") from None
    try:
        out = run_answers(args.run, out, trials=trials, workers=args.workers,
                          limit=args.limit, progress=not args.no_progress)
    except ValueError as e:
        raise SystemExit(f"igsf-harness answers: {e}") from None
    print(f"wrote {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return {"run": cmd_run, "report": cmd_report, "answers": cmd_answers,
            "reach-samples": cmd_reach_samples}[args.cmd](args)


if __name__ == "__main__":
    sys.exit(main())
