"""``igsf-client``: plan grasps for a cloud file from the command line.

    igsf-client plan mug.ply --task handover -n 5          # a table
    igsf-client plan scan.pcd --task pour --json > out.json
    igsf-client plan cloud.npy --task lift --save result.json
    igsf-client plan scene.ply --task pour --up 0,-1,0 --target-indices mug.txt \\
        --approach 0,0,1,60                                # a scene, camera frame
    igsf-client plan run.bag --topic /camera/points --index 3 --task pour \\
        --format ros --mcap-out plan.mcap                  # ROS: see docs/ros.md
    igsf-client tasks | models | health

The server comes from ``--server`` or ``IGSF_SERVER`` (default http://127.0.0.1:8000),
the API key from ``--api-key`` or ``IGSF_API_KEY``. Clouds: PLY, PCD (ascii/binary), NPY,
XYZ/TXT/CSV (see ``client.io``); with the ``ros`` extra also a ``sensor_msgs/PointCloud2``
from a ROS 1 bag, a ROS 2 bag (sqlite3 or MCAP) or an MCAP file (``client.ros``).

Exit codes: 0 success; 1 the service is up but not ready (``health``); 2 bad usage, an
unreadable cloud file or a request the service refused (4xx); 3 the service could not
be reached, timed out or failed (5xx, 503 after retries).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Optional, Sequence

import httpx
import numpy as np

from contract.limits import DEFAULT_NUM_GRASPS, MAX_GRASPS, MIN_GRASPS

from .http import GraspClient, GraspServiceError, PlanResult
from .io import load_cloud

PROG = "igsf-client"
DEFAULT_SERVER = "http://127.0.0.1:8000"
EXIT_OK, EXIT_NOT_READY, EXIT_BAD_INPUT, EXIT_UNREACHABLE = 0, 1, 2, 3
FORMATS = ("table", "json", "ros", "ros-json")
#: The frame named in ROS output for a cloud file, which has none.
FILE_FRAME = "cloud"


class _Fail(Exception):
    def __init__(self, message: str, code: int):
        super().__init__(message)
        self.code = code


def _add_connection(p: argparse.ArgumentParser, *, top: bool) -> None:
    # On subcommands the defaults are suppressed so that `igsf-client --server X plan ...`
    # and `igsf-client plan ... --server X` both work without one overwriting the other.
    d = (lambda v: v) if top else (lambda v: argparse.SUPPRESS)
    p.add_argument("--server", default=d(os.environ.get("IGSF_SERVER") or DEFAULT_SERVER),
                   help="service URL (env IGSF_SERVER; default %s)" % DEFAULT_SERVER)
    p.add_argument("--api-key", default=d(os.environ.get("IGSF_API_KEY") or None),
                   help="API key sent as x-api-key (env IGSF_API_KEY)")
    p.add_argument("--timeout", type=_positive_float, default=d(30.0), metavar="S",
                   help="seconds to wait for an answer (default 30)")


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"{text} must be > 0")
    return v


def _num_grasps(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if not MIN_GRASPS <= v <= MAX_GRASPS:
        raise argparse.ArgumentTypeError(f"{v} is out of range; give {MIN_GRASPS} to "
                                         f"{MAX_GRASPS}")
    return v


def _floats(*counts: int):
    """An argparse type: comma-separated numbers, as many as one of ``counts``."""
    def parse(text: str) -> list[float]:
        try:
            v = [float(x) for x in text.replace(" ", "").split(",") if x]
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not comma-separated numbers") \
                from None
        if len(v) not in counts:
            raise argparse.ArgumentTypeError(
                f"{text!r}: give {' or '.join(map(str, counts))} numbers, got {len(v)}")
        return v
    return parse


def _reach(base: list[float]) -> dict:
    """``--reach-base`` as the request's ``reach`` (the Panda's)."""
    pose = {"position": base[:3], **({"quat": base[3:]} if len(base) == 7 else {})}
    return {"robot": "panda", "base": pose}


def _target(args: argparse.Namespace, cloud) -> Optional[dict]:
    """The request's ``target`` from ``--target-box`` / ``--target-indices``."""
    if args.target_box is not None:
        b = args.target_box
        box = {"center": b[:3], "size": b[3:6]}
        if len(b) == 10:
            box["quat"] = b[6:]
        return {"box": box}
    if args.target_indices is None:
        return None
    path = args.target_indices
    try:
        if path.suffix == ".npy":
            rows = np.load(path, allow_pickle=False)
        else:
            rows = np.array(path.read_text().replace(",", " ").split(), dtype=np.float64)
        rows = np.asarray(rows).reshape(-1)
        if not np.all(np.mod(rows, 1) == 0):
            raise ValueError("indices must be integers")
        return {"indices": cloud.indices_of_rows(rows.astype(np.int64)).tolist()}
    except (OSError, ValueError) as exc:
        raise _Fail(f"--target-indices {path}: {exc}", EXIT_BAD_INPUT) from None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description="Client of the IGSF task-oriented grasp service.",
        epilog="exit codes: 0 ok, 1 not ready, 2 bad input or refused request, "
               "3 service unreachable or failed",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_connection(parser, top=True)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    plan = sub.add_parser("plan", help="plan grasps for a cloud file and a task",
                          description="Plan ranked 6-DoF grasps for one object cloud. Poses "
                          "are [x y z qw qx qy qz] (metres, grasp centre) in the cloud's frame.")
    plan.add_argument("cloud", type=Path, metavar="CLOUD",
                      help="point cloud file: .ply, .pcd, .npy, .xyz, .txt, .csv; or a "
                      "recording: a ROS 1 .bag, a ROS 2 bag folder, .db3 or .mcap")
    rec = plan.add_argument_group("recordings (the ros extra; docs/ros.md)")
    rec.add_argument("--topic", help="the sensor_msgs/PointCloud2 topic (default: the "
                     "recording's only one)")
    pick = rec.add_mutually_exclusive_group()
    pick.add_argument("--index", type=int, metavar="N",
                      help="the topic's N-th message, 0-based, negative from the end "
                      "(default 0)")
    pick.add_argument("--stamp", metavar="T", help="the message whose header stamp is "
                      "nearest T (seconds since the epoch, e.g. 1700000000.25)")
    rec.add_argument("--frame-id", metavar="ID",
                     help="the frame of the ROS output (default: the message's "
                     "header.frame_id; for a cloud file, 'cloud')")
    rec.add_argument("--mcap-out", type=Path, metavar="OUT.mcap",
                     help="also write the cloud, the affordance map, the grasps and the "
                     "hand outlines as an MCAP file Foxglove opens")
    plan.add_argument("--task", required=True, help="task name (see `igsf-client tasks`)")
    plan.add_argument("-n", "--num-grasps", type=_num_grasps, default=DEFAULT_NUM_GRASPS,
                      metavar="N", help=f"grasps to return, {MIN_GRASPS}-{MAX_GRASPS} "
                                        f"(default {DEFAULT_NUM_GRASPS})")
    plan.add_argument("--no-refine", action="store_true", help="skip the refinement")
    plan.add_argument("--mode", help="planner mode: igsf (default), stability_only, "
                      "affordance_only, random")
    plan.add_argument("--model", help="a hosted model (see `igsf-client models`)")
    plan.add_argument("--gripper", metavar="NAME",
                      help="plan for this hosted gripper (see `igsf-client grippers`; "
                      "default panda): its collision geometry, opening and base offset")
    plan.add_argument("--format", choices=FORMATS, default=None,
                      help="output: table (default), json (the full response), ros "
                      "(moveit_msgs/Grasp mappings and a PoseArray as YAML), ros-json "
                      "(the same as JSON)")
    plan.add_argument("--json", action="store_true", help="the same as --format json")
    plan.add_argument("--save", type=Path, metavar="OUT.json",
                      help="also write the full response (GraspResponse JSON) to a file")
    plan.add_argument("--up", type=_floats(3), metavar="X,Y,Z",
                      help="the direction opposite gravity in the cloud's frame (default: "
                      "estimated with a target, else +z); a leading minus needs "
                      "--up=-X,Y,Z")
    target = plan.add_mutually_exclusive_group()
    target.add_argument("--target-box", type=_floats(6, 10),
                        metavar="CX,CY,CZ,SX,SY,SZ[,QW,QX,QY,QZ]",
                        help="the object to grasp in a scene: the points in this box "
                        "(centre, full sizes, optional orientation); the rest are obstacles")
    target.add_argument("--target-indices", type=Path, metavar="FILE",
                        help="the object to grasp in a scene: a file of point indices (rows "
                        "of CLOUD, or for a recording the message's flat point index, "
                        "row x width + column; whitespace/comma separated text or .npy)")
    plan.add_argument("--approach", type=_floats(4), metavar="DX,DY,DZ,DEG",
                      help="only grasps approaching within DEG degrees of this direction")
    plan.add_argument("--reach-base", type=_floats(3, 7), metavar="X,Y,Z[,QW,QX,QY,QZ]",
                      help="only grasps a Panda arm reaches with its base at this pose "
                      "(cloud frame; orientation optional)")
    plan.add_argument("--no-affordance", action="store_true",
                      help="leave the per-point affordance maps out of --json/--save output "
                      "(the table never needs them)")
    _add_connection(plan, top=False)

    for name, text in (("tasks", "list the tasks and their target regions"),
                       ("models", "list the hosted models"),
                       ("grippers", "list the hosted grippers and their dimensions"),
                       ("health", "check that the service is live and ready")):
        p = sub.add_parser(name, help=text, description=text)
        if name != "health":
            p.add_argument("--json", action="store_true", help="print JSON")
        _add_connection(p, top=False)
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return _COMMANDS[args.command](args)
    except _Fail as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return exc.code
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # the reader went away (`igsf-client tasks | head -1`)
        try:  # keep Python from reporting the pipe again while flushing at exit
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115
        except OSError:
            pass
        return 0


def _client(args: argparse.Namespace) -> GraspClient:
    return GraspClient(args.server, api_key=args.api_key, timeout=args.timeout)


def _call(args: argparse.Namespace, fn):
    """Run ``fn(client)``; service and transport failures become one readable line."""
    try:
        with _client(args) as c:
            return fn(c)
    except GraspServiceError as exc:
        code = EXIT_BAD_INPUT if 400 <= exc.status < 500 else EXIT_UNREACHABLE
        hint = " (give --api-key or set IGSF_API_KEY)" if exc.status == 401 else ""
        raise _Fail(f"the service refused the request: HTTP {exc.status}: {exc.detail}{hint}"
                    if code == EXIT_BAD_INPUT else
                    f"the service failed: HTTP {exc.status}: {exc.detail}", code) from None
    except httpx.TimeoutException:
        raise _Fail(f"no answer from {args.server} within {args.timeout:g} s "
                    "(raise --timeout?)", EXIT_UNREACHABLE) from None
    except httpx.ConnectError as exc:
        raise _Fail(f"cannot reach the service at {args.server} ({_reason(exc)}); is it "
                    "running? (`igsf serve`; or set --server / IGSF_SERVER)",
                    EXIT_UNREACHABLE) from None
    except (httpx.InvalidURL, httpx.UnsupportedProtocol) as exc:
        raise _Fail(f"bad --server URL {args.server!r}: {exc}", EXIT_BAD_INPUT) from None
    except httpx.HTTPError as exc:
        raise _Fail(f"talking to {args.server} failed: {_reason(exc)}",
                    EXIT_UNREACHABLE) from None
    except ValueError as exc:  # a body that is not the contract's JSON
        raise _Fail(f"unexpected answer from {args.server}: {exc}", EXIT_UNREACHABLE) from None


def _reason(exc: Exception) -> str:
    text = str(exc).strip()
    return text.splitlines()[-1] if text else type(exc).__name__


# --------------------------------------------------------------------------- commands
def _load(args: argparse.Namespace):
    """The cloud of ``plan``: a file (``client.io``) or a recording's message
    (``client.ros.bag``); a ``_Fail`` with one line when it cannot be read."""
    picked = [f for f, v in (("--topic", args.topic), ("--index", args.index),
                             ("--stamp", args.stamp)) if v is not None]
    from .ros.bag import is_recording  # numpy only; rosbags is imported when reading

    if is_recording(args.cloud):
        from .ros.bag import parse_stamp, read_cloud

        try:
            stamp = None if args.stamp is None else parse_stamp(args.stamp)
        except ValueError as exc:
            raise _Fail(f"--stamp: {exc}", EXIT_BAD_INPUT) from None
        try:
            return read_cloud(args.cloud, args.topic, index=args.index, stamp_ns=stamp)
        except ValueError as exc:
            raise _Fail(str(exc), EXIT_BAD_INPUT) from None
    if picked:
        raise _Fail(f"{', '.join(picked)} only apply to recordings (.bag, .mcap, .db3, a "
                    f"ROS 2 bag folder); {args.cloud} is a cloud file", EXIT_BAD_INPUT)
    try:
        return load_cloud(args.cloud)
    except ValueError as exc:
        raise _Fail(str(exc), EXIT_BAD_INPUT) from None


def cmd_plan(args: argparse.Namespace) -> int:
    fmt = "json" if args.json else (args.format or "table")
    if args.json and args.format not in (None, "json"):
        raise _Fail(f"--json and --format {args.format} disagree; give one",
                    EXIT_BAD_INPUT)
    if args.gripper not in (None, "panda") and (fmt in ("ros", "ros-json")
                                                or args.mcap_out is not None):
        raise _Fail(f"--format ros and --mcap-out describe the Panda hand's links and "
                    f"outline; for --gripper {args.gripper} use --format json (each grasp's "
                    f"base_transform is that gripper's)", EXIT_BAD_INPUT)
    cloud = _load(args)
    note = f"read {len(cloud.points)} points from {args.cloud} ({cloud.format})"
    if cloud.dropped:
        note += f"; dropped {cloud.dropped} of {cloud.total} rows with NaN/Inf"
    print(note, file=sys.stderr)
    frame_id = args.frame_id or getattr(cloud, "frame_id", None) or FILE_FRAME
    stamp = getattr(cloud, "stamp", (0, 0))
    full = (fmt == "json" or args.save is not None or args.mcap_out is not None) \
        and not args.no_affordance
    target = _target(args, cloud)
    result: PlanResult = _call(args, lambda c: c.plan(
        cloud.points, args.task, num_grasps=args.num_grasps, refine=not args.no_refine,
        return_affordance=full, model=args.model, mode=args.mode, up=args.up,
        target=target, gripper=args.gripper,
        approach=None if args.approach is None else (args.approach[:3], args.approach[3]),
        reach=None if args.reach_base is None else _reach(args.reach_base)))
    text = result.response.model_dump_json(indent=2)
    if args.save is not None:
        try:
            args.save.write_text(text + "\n")
        except OSError as exc:
            raise _Fail(f"cannot write {args.save}: {exc.strerror or exc}",
                        EXIT_BAD_INPUT) from None
        print(f"saved the response to {args.save}", file=sys.stderr)
    if args.mcap_out is not None:
        from .ros import RosInputError
        from .ros.recording import write_plan

        try:
            write_plan(args.mcap_out, cloud.points, result.response, frame_id=frame_id,
                       stamp=stamp, extra={"source": _source(args, cloud)})
        except RosInputError as exc:
            raise _Fail(str(exc), EXIT_BAD_INPUT) from None
        print(f"wrote {args.mcap_out} (open it in Foxglove)", file=sys.stderr)
    if fmt in ("ros", "ros-json"):
        from .ros.messages import grasp_messages, to_json, to_yaml

        doc = grasp_messages(result.response, frame_id, stamp, source=_source(args, cloud))
        if fmt == "ros-json":
            print(to_json(doc))
        else:
            print("# moveit_msgs/Grasp mappings and a geometry_msgs/PoseArray (docs/ros.md);"
                  "\n# grasp_pose is the grasp centre between the finger pads, not the hand"
                  " base:\n# see tcp for the fixed offsets to the hand base and panda_hand")
            print(to_yaml(doc))
        return EXIT_OK
    print(text if fmt == "json" else format_table(result))
    return EXIT_OK


def _source(args: argparse.Namespace, cloud) -> str:
    topic = getattr(cloud, "topic", None)
    if topic is None:
        return str(args.cloud)
    return f"{args.cloud} {topic} message {cloud.position} of {cloud.count}"


def format_table(result: PlanResult) -> str:
    """The grasps of a result as a fixed-width table, best first."""
    r = result.response
    t = r.timing_ms
    lines = [f"task {r.task}, model {r.model.name} v{r.model.version} "
             f"({r.model.sha256[:12]}), {len(r.grasps)} grasps, {t.total:.1f} ms "
             f"(preprocess {t.preprocess:.1f}, inference {t.inference:.1f}, "
             f"refine {t.refine:.1f})"]
    if r.reason:
        lines.append(f"note: {r.reason}")
    if not r.grasps:
        lines.append("no grasps")
        return "\n".join(lines)
    cols = ("rank", "x", "y", "z", "qw", "qx", "qy", "qz", "width", "opening", "stability",
            "affordance", "contact°", "score", "flags")
    widths = (4, 8, 8, 8, 7, 7, 7, 7, 7, 7, 9, 10, 8, 7)
    lines.append(" ".join(c.rjust(w) for c, w in zip(cols[:-1], widths, strict=True)) + "  flags")
    for i, g in enumerate(r.grasps, 1):
        flags = ("R" if g.refined else "-") + ("C" if g.collision_free else "-") + \
                ("I" if g.inside else "-")
        x, y, z, qw, qx, qy, qz = g.pose
        cells = [f"{i}", f"{x:.4f}", f"{y:.4f}", f"{z:.4f}", f"{qw:.4f}", f"{qx:.4f}",
                 f"{qy:.4f}", f"{qz:.4f}", f"{g.width:.4f}", f"{g.opening:.3f}",
                 f"{g.stability:.3f}",
                 f"{g.affordance:.3f}", f"{g.contact_angle:.1f}", f"{g.score:.3f}"]
        row = " ".join(c.rjust(w) for c, w in zip(cells, widths, strict=True))
        lines.append(f"{row}  {flags}")
    lines.append("x y z, width, opening in metres (grasp centre, cloud frame; opening: how "
                 "far to open before approaching); contact°: closing "
                 "axis vs the surface at the contacts; flags: R refined, C collision-free, "
                 "I inside the cloud's hull")
    return "\n".join(lines)


def cmd_tasks(args: argparse.Namespace) -> int:
    body = _call(args, lambda c: c.tasks())
    if args.json:
        print(json.dumps(body, indent=2))
        return EXIT_OK
    tasks = body.get("tasks", {})
    pad = max((len(t) for t in tasks), default=0)
    for task, regions in tasks.items():
        print(f"{task.ljust(pad)}  {', '.join(regions)}")
    return EXIT_OK


def cmd_models(args: argparse.Namespace) -> int:
    body = _call(args, lambda c: c.models())
    if args.json:
        print(json.dumps(body, indent=2))
        return EXIT_OK
    default = body.get("default")
    for name, info in body.get("models", {}).items():
        mark = " (default)" if name == default else ""
        print(f"{name}{mark}: {info.get('name', '?')} v{info.get('version', '?')} "
              f"sha256 {str(info.get('sha256', ''))[:12]}, config {info.get('config', '?')}, "
              f"device {info.get('device', '?')}, modes {', '.join(info.get('modes', []))}")
    return EXIT_OK


def cmd_grippers(args: argparse.Namespace) -> int:
    body = _call(args, lambda c: c.grippers())
    if args.json:
        print(json.dumps(body, indent=2))
        return EXIT_OK
    default = body.get("default")
    for name, d in body.get("grippers", {}).items():
        mark = " (default)" if name == default else ""
        palm = "x".join(f"{1000 * v:.0f}" for v in d.get("palm", []))
        print(f"{name}{mark}: opening {1000 * d['max_opening']:.1f} mm, base to centre "
              f"{1000 * d['base_to_centre']:.1f} mm, fingers {1000 * d['finger_length']:.1f}"
              f" x {1000 * d['finger_width']:.1f} x {1000 * d['finger_thickness']:.2f} mm, "
              f"palm {palm} mm" + (f", mesh {d['mesh']}" if d.get("mesh") else ""))
    return EXIT_OK


def cmd_health(args: argparse.Namespace) -> int:
    def check(c: GraspClient):
        return c.health(), c.ready()

    live, ready = _call(args, check)
    status = live.get("status", "?") if isinstance(live, dict) else live
    print(f"{args.server}: live ({status}), {'ready' if ready else 'NOT ready'}")
    return EXIT_OK if ready else EXIT_NOT_READY


_COMMANDS = {"plan": cmd_plan, "tasks": cmd_tasks, "models": cmd_models,
             "grippers": cmd_grippers, "health": cmd_health}


if __name__ == "__main__":
    sys.exit(main())
