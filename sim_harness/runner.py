"""Run the protocol: objects x tasks x trials for one method, in parallel worker
processes (each with its own PyBullet client and HTTP client) or as Ray tasks on a
cluster (``RunConfig.ray``, docs/ray.md), appending one JSON line per finished trial to
``<out>/trials.jsonl``.

Resumable: a trial whose key (``method|object|task|index``) already has an ``ok`` row is
skipped; error rows (connection lost, harness crash) are retried. Reproducible: a trial's
seed is a SHA-256 of ``(base seed, object, task, index)``, the same for every method, so
all methods see the same object poses and camera views (paired comparisons).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shlex
import socket
import subprocess
import sys
import time
import traceback
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional, Sequence

from model.data import ray_backend
from model.data.lifetime import PDEATHSIG_WORKS, die_with_parent, sigterm_exits

from .clutter import choose_neighbours
from .methods import Method
from .trial import (
    TrialConfig,
    TrialRunner,
    TrialSpec,
    check_run_name,
    run_name,
    trial_config_dict,
)

TRIALS_FILE = "trials.jsonl"
RUNS_FILE = "runs.jsonl"
DEFAULT_TASKS = ("pour", "handover", "drink", "lift", "grasp")
#: How ``--spawn-server`` starts the service; ``{python}``, ``{host}``, ``{port}`` are
#: filled in. The app factory reads ``IGSF_*`` settings from the environment.
DEFAULT_SERVER_CMD = (
    "{python} -m uvicorn --factory service.app:create_app --host {host} --port {port}"
)


@dataclass(frozen=True)
class NodeServers:
    """``--spawn-server`` on Ray: one service per node of the cluster, started on it for
    the run (``cmd`` as ``SpawnedServer``'s, ``env`` on top of the node's environment),
    which that node's trials use at 127.0.0.1."""

    cmd: str = DEFAULT_SERVER_CMD
    env: dict = field(default_factory=dict)


def trial_seed(obj: str, task: str, index: int, base: int = 0) -> int:
    """A stable 63-bit seed for one trial (never Python's salted ``hash``)."""
    digest = hashlib.sha256(f"{base}|{obj}|{task}|{index}".encode()).digest()
    return int.from_bytes(digest[:8], "little") & ((1 << 63) - 1)


@dataclass
class RunConfig:
    out: Path
    objects: Sequence[Path]
    method: Method
    tasks: Sequence[str] = DEFAULT_TASKS
    trials: int = 10
    server: Optional[str] = None
    api_key: Optional[str] = None
    workers: int = 1
    seed: int = 0
    trial: TrialConfig = field(default_factory=TrialConfig)
    progress: bool = True
    limit: Optional[int] = None  # run at most this many trials (quick checks)
    #: Instead of the service at ``server``: a picklable callable returning a planner
    #: (``trial.Planner``), e.g. for offline tests or a planner in another process.
    planner_factory: Optional[Callable[[], Callable]] = None
    #: Resume into a folder whose config.json differs in method, seed or trial settings.
    allow_mixed: bool = False
    #: Report the trials under this name instead of the method's, e.g. ``igsf_contact``
    #: for ``igsf`` against a service with other planner settings; the trial seeds do not
    #: depend on it, so two runs of one method pair trial by trial.
    run_name: Optional[str] = None
    #: A folder for one MCAP recording per trial (``trial.TrialRunner``); None: none.
    #: Not a pinned setting: it changes what is kept, not what a trial measures.
    mcap: Optional[Path] = None
    #: Run the trials as Ray tasks: a cluster's address, ``auto``, or
    #: ``ray_backend.LOCAL`` (a local instance of ``workers`` CPUs); None: processes.
    ray: Optional[str] = None
    #: With ``ray``, instead of ``server``: a service spawned on every node.
    node_servers: Optional[NodeServers] = None

    def __post_init__(self) -> None:
        self.out = Path(self.out)
        if self.trials < 1:
            raise ValueError(f"trials must be >= 1, got {self.trials}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        if not self.objects:
            raise ValueError("no objects to run on")
        if not self.tasks:
            raise ValueError("no tasks to run")
        check_run_name(self.run_name)
        if self.node_servers is not None and self.ray is None:
            raise ValueError("a service per node (node_servers) needs ray: without it, "
                             "use SpawnedServer")


def make_specs(cfg: RunConfig) -> list[TrialSpec]:
    """Every trial of the run, grouped by object (a worker keeps its objects loaded). In
    a clutter run each trial's neighbours are drawn from the run's other objects, from
    the trial's seed (so the same objects list gives the same scenes)."""
    specs = []
    m = cfg.method
    clutter = cfg.trial.clutter
    folders = [str(f) for f in cfg.objects]
    if clutter is not None and len(folders) < 2:
        raise ValueError("a clutter run needs at least two objects (neighbours are drawn "
                         "from the run's other objects)")
    for folder in folders:
        name = json.loads((Path(folder) / "object.json").read_text())["name"]
        for task in cfg.tasks:
            for i in range(cfg.trials):
                seed = trial_seed(name, task, i, cfg.seed)
                near = () if clutter is None else tuple(
                    choose_neighbours(seed, folder, folders, clutter.objects))
                specs.append(
                    TrialSpec(
                        folder,
                        name,
                        task,
                        i,
                        seed,
                        m.name,
                        m.model,
                        m.mode,
                        m.refine,
                        cfg.trial.robot,
                        cfg.run_name,
                        neighbours=near,
                        gripper=cfg.trial.gripper,
                    )
                )
    return specs


def read_rows(path: str | Path) -> list[dict]:
    """Rows of a ``trials.jsonl`` (a half-written last line is ignored)."""
    path = Path(path)
    if path.is_dir():
        path = path / TRIALS_FILE
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line:
            continue
        try:
            rows.append(json.loads(line))
        except ValueError:
            continue
    return rows


def finished_keys(path: str | Path) -> set[str]:
    """Keys of the trials already done (``ok`` rows; error rows are retried)."""
    return {r["key"] for r in read_rows(path) if r.get("status") == "ok" and "key" in r}


def latest_rows(rows: Sequence[dict], key=None) -> list[dict]:
    """One row per key (``key(row)``, default the trial key): the last ``ok`` row, else
    the last error row."""
    best: dict = {}
    for r in rows:
        k = r.get("key") if key is None else key(r)
        if k is None:
            continue
        if r.get("status") == "ok" or best.get(k, {}).get("status") != "ok":
            best[k] = r
    return list(best.values())


# ------------------------------------------------------------------ workers
_RUNNER: Optional[TrialRunner] = None


def _init_worker(
    trial_cfg: TrialConfig,
    url: Optional[str],
    api_key: Optional[str],
    out: str,
    planner_factory=None,
    parent: Optional[int] = None,
    mcap: Optional[str] = None,
) -> None:
    global _RUNNER
    from .trial import ServicePlanner

    if parent is not None:  # a pool worker (not the harness itself, with one worker)
        die_with_parent(parent)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    planner = (
        planner_factory()
        if planner_factory is not None
        else ServicePlanner(url, api_key=api_key, affordance=mcap is not None)
    )
    _RUNNER = TrialRunner(trial_cfg, planner, out, mcap_dir=mcap)


def _work(spec: TrialSpec) -> dict:
    try:
        return _RUNNER.run(spec)
    except Exception as e:  # a harness or connection failure: recorded, retried on resume
        return _error_row(spec, f"{type(e).__name__}: {e}", traceback.format_exc(limit=6))


def _error_row(spec: TrialSpec, error: str, tb: Optional[str] = None) -> dict:
    return {
        "key": spec.key,
        "status": "error",
        "run": spec.run,
        "method": spec.method,
        "robot": spec.robot,
        "object": spec.object,
        "task": spec.task,
        "trial": spec.index,
        "seed": spec.seed,
        "error": error,
        "traceback": tb,
    }


#: Which run the Ray worker's ``_RUNNER`` was made for (a worker outlives its tasks).
_RUNNER_RUN: Optional[str] = None


def _ray_trial(setup: dict, spec: TrialSpec) -> dict:
    """One trial as a Ray task. A Ray worker runs many trials of a run: the first builds
    its runner (what the pool's initializer does), the rest reuse it and its loaded
    objects. ``setup`` holds ``_init_worker``'s arguments, the run's id, and either the
    shared service's URL or every node's own (``services``, node id -> URL)."""
    global _RUNNER, _RUNNER_RUN
    if _RUNNER_RUN != setup["run"]:
        import ray

        url = setup["server"]
        if setup["services"] is not None:
            url = setup["services"].get(ray.get_runtime_context().get_node_id())
            if url is None:
                return _error_row(spec, "no planning service on this Ray node (it joined the "
                                  "cluster after the run started); run again to resume")
        if _RUNNER is not None:
            _RUNNER.close()
        _RUNNER = None
        _init_worker(setup["trial"], url, setup["api_key"], setup["out"],
                     setup["planner_factory"], mcap=setup["mcap"])
        _RUNNER_RUN = setup["run"]
    return _work(spec)


class _NodeService:
    """A Ray actor holding one node's ``SpawnedServer`` for a run (``NodeServers``)."""

    def __init__(self, servers: NodeServers, out: str):
        import ray

        self.node = ray.get_runtime_context().get_node_id()
        ip = ray.util.get_node_ip_address()
        self.server = SpawnedServer(servers.cmd, env=servers.env,
                                    log=Path(out) / f"server-{ip}.log")

    def start(self, method: Method, tasks: Sequence[str], api_key: Optional[str]) -> dict:
        """Start the service and check it offers the run's method and tasks; the error,
        if any, as one line (``check_server``'s)."""
        try:
            self.server.start()
            check_server(self.server.url, method, tasks, api_key)
        except (RuntimeError, TimeoutError, ValueError) as e:
            self.server.stop()
            return {"node": self.node, "error": str(e)}
        return {"node": self.node, "url": self.server.url}

    def stop(self) -> None:
        self.server.stop()


def _start_node_services(ray, cfg: RunConfig) -> tuple[dict, list]:
    """One ``_NodeService`` on every live node with CPUs: (node id -> URL, the actors).
    They hold no CPU of Ray's: the trials' CPUs are the ones ``workers`` sizes, and the
    service shares its node's cores with them (docs/ray.md, sizing)."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    actor = ray.remote(num_cpus=0)(_NodeService)
    actors = [
        actor.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False))
        .remote(cfg.node_servers, str(cfg.out))
        for n in ray.nodes()
        if n.get("Alive") and n.get("Resources", {}).get("CPU", 0) > 0
    ]
    started = ray_backend.gathered(
        ray, [a.start.remote(cfg.method, list(cfg.tasks), cfg.api_key) for a in actors])
    bad = [s for s in started if "error" in s]
    if bad:
        _stop_node_services(ray, actors)
        raise RuntimeError(f"the service did not start on {len(bad)} of {len(actors)} Ray "
                           f"nodes; node {bad[0]['node'][:12]}: {bad[0]['error']}")
    return {s["node"]: s["url"] for s in started}, actors


def _stop_node_services(ray, actors: list) -> None:
    try:
        ray.get([a.stop.remote() for a in actors], timeout=30)
    finally:
        for a in actors:
            ray.kill(a)


def _absolute_spec(spec: TrialSpec) -> TrialSpec:
    """A Ray worker, maybe on another node, does not share the driver's working
    directory: object folders go to it absolute (the same path on every node)."""
    return dataclasses.replace(
        spec,
        object_folder=str(Path(spec.object_folder).absolute()),
        neighbours=tuple(str(Path(n).absolute()) for n in spec.neighbours),
    )


def _run_on_ray(cfg: RunConfig, todo: Sequence[TrialSpec], mcap: Optional[str], record) -> None:
    """The trials as Ray tasks (``_ray_trial``). A trial whose worker died on every
    attempt Ray gave it is recorded as an error row, which a rerun retries."""
    with ray_backend.connected(cfg.ray, cfg.workers, "igsf-harness") as ray:
        services, actors = (None, [])
        if cfg.node_servers is not None:
            services, actors = _start_node_services(ray, cfg)
        try:
            setup = ray.put({
                "run": uuid.uuid4().hex,
                "trial": cfg.trial,
                "server": cfg.server,
                "services": services,
                "api_key": cfg.api_key,
                "out": str(cfg.out.absolute()),
                "planner_factory": cfg.planner_factory,
                "mcap": None if mcap is None else str(Path(mcap).absolute()),
            })
            units = [(setup, _absolute_spec(s)) for s in todo]
            with ray_backend.submitted(ray, _ray_trial, units) as finished:
                for (_, spec), row in finished:
                    if isinstance(row, ray_backend.Failure):
                        row = _error_row(spec, f"the Ray worker failed on every attempt: "
                                               f"{row.error}")
                    record(row)
        finally:
            if actors:
                _stop_node_services(ray, actors)


def _postfix(stats: dict) -> dict:
    n = max(stats["n"], 1)
    return {
        "GSR": f"{100 * stats['success'] / n:.1f}%",
        "TA": f"{100 * stats['ta'] / n:.1f}%",
        "err": stats["errors"],
    }


def run(cfg: RunConfig) -> dict:
    """Run every unfinished trial; returns counts, wall time and trials per minute."""
    if cfg.server is None and cfg.planner_factory is None and cfg.node_servers is None:
        raise ValueError("RunConfig.server is not set (a URL, or SpawnedServer(...).url)")
    cfg.out.mkdir(parents=True, exist_ok=True)
    if cfg.planner_factory is None and cfg.node_servers is None:
        check_server(cfg.server, cfg.method, cfg.tasks, cfg.api_key)
    specs = make_specs(cfg)
    done = finished_keys(cfg.out)
    todo = [s for s in specs if s.key not in done]
    if cfg.limit is not None:
        todo = todo[: cfg.limit]
    _check_same_config(cfg)
    mcap = None if cfg.mcap is None else str(cfg.mcap)
    if mcap is not None:
        from client.ros import need

        need("mcap_ros2.writer", "--mcap")  # fail now, not in every trial
        need("rosbags.typesys", "--mcap")
    (cfg.out / "config.json").write_text(json.dumps(_config_json(cfg), indent=2) + "\n")
    t0 = time.perf_counter()
    stats = {"n": 0, "success": 0, "ta": 0, "errors": 0}
    bar = None
    if cfg.progress:
        from tqdm import tqdm

        bar = tqdm(
            total=len(todo),
            desc=f"{cfg.run_name or cfg.method.name} ({cfg.trial.robot})",
            unit="trial",
            dynamic_ncols=True,
        )
    out_path = cfg.out / TRIALS_FILE
    try:
        with sigterm_exits(), open(out_path, "a") as f:

            def record(row: dict) -> None:
                f.write(json.dumps(row, separators=(",", ":")) + "\n")
                f.flush()
                if row.get("status") == "ok":
                    stats["n"] += 1
                    stats["success"] += int(row["flags"]["success"])
                    stats["ta"] += int(row["flags"]["task_aligned"])
                else:
                    stats["errors"] += 1
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(_postfix(stats))

            if cfg.ray is not None:
                if todo:  # else no Ray instance to start, nor services to spawn
                    _run_on_ray(cfg, todo, mcap, record)
            elif cfg.workers == 1 or len(todo) <= 1:
                _init_worker(cfg.trial, cfg.server, cfg.api_key, str(cfg.out), cfg.planner_factory,
                             mcap=mcap)
                try:
                    for spec in todo:
                        record(_work(spec))
                finally:
                    _RUNNER.close()
            else:
                import multiprocessing as mp
                from concurrent.futures import ProcessPoolExecutor, as_completed

                with ProcessPoolExecutor(
                    cfg.workers,
                    mp_context=mp.get_context("spawn"),
                    initializer=_init_worker,
                    initargs=(
                        cfg.trial,
                        cfg.server,
                        cfg.api_key,
                        str(cfg.out),
                        cfg.planner_factory,
                        os.getpid(),
                        mcap,
                    ),
                ) as pool:
                    futures = [pool.submit(_work, s) for s in todo]
                    try:
                        for fut in as_completed(futures):
                            record(fut.result())
                    except BaseException:  # Ctrl-C, SIGTERM: the queued trials never run
                        for fut in futures:
                            fut.cancel()
                        raise
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - t0
    summary = {
        "run": run_name(cfg.run_name or cfg.method.name,
                        cfg.trial.robot if cfg.trial.gripper == "panda"
                        else f"{cfg.trial.robot}:{cfg.trial.gripper}",
                        cfg.trial.clutter is not None),
        "method": cfg.method.name,
        "robot": cfg.trial.robot,
        "workers": cfg.workers,
        "planned": len(specs),
        "skipped": len(specs) - len(todo),
        "ran": stats["n"],
        "errors": stats["errors"],
        "wall_s": round(wall, 2),
        "trials_per_min": round(60 * (stats["n"] + stats["errors"]) / wall, 2)
        if wall > 0
        else None,
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    with open(cfg.out / RUNS_FILE, "a") as f:
        f.write(json.dumps(summary) + "\n")
    return summary


#: Settings that change what a trial measures: a folder must not mix them.
_PINNED = ("method", "run_name", "seed", "trial")
#: What of a method changes its trials (what it sends to the service).
_METHOD_PINNED = ("name", "model", "mode", "refine")


def _check_same_config(cfg: RunConfig) -> None:
    path = cfg.out / "config.json"
    if cfg.allow_mixed or not path.is_file() or not finished_keys(cfg.out):
        return
    old = json.loads(path.read_text())
    new = json.loads(json.dumps(_config_json(cfg)))
    for d in (old, new):  # a method's label, table and recipe text describe it, no more
        if isinstance(d.get("method"), dict):
            d["method"] = {k: d["method"].get(k) for k in _METHOD_PINNED}
    diff = [k for k in _PINNED if old.get(k) != new.get(k)]
    if diff:
        raise ValueError(
            f"{cfg.out} holds trials made with a different {', '.join(diff)}; resuming would "
            "mix two experiments in one folder. Use another --out (or allow_mixed=True)."
        )


def _config_json(cfg: RunConfig) -> dict:
    return {
        "method": cfg.method.__dict__,
        "run_name": cfg.run_name,
        "tasks": list(cfg.tasks),
        "trials": cfg.trials,
        "objects": [str(o) for o in cfg.objects],
        "server": cfg.server,
        "seed": cfg.seed,
        "workers": cfg.workers,
        "trial": trial_config_dict(cfg.trial),
    }


# ------------------------------------------------------------------ the service
def check_server(
    url: str,
    method: Method,
    tasks: Sequence[str],
    api_key: Optional[str] = None,
) -> dict:
    """Fail early, readably, when the service lacks the method's model, mode or a task."""
    from client import GraspClient

    with GraspClient(url, api_key=api_key, timeout=30.0) as c:
        if not c.ready():
            raise RuntimeError(f"the service at {url} is not ready (GET /readyz)")
        models = c.models()
        known = c.tasks().get("tasks", {})
    hosted = models.get("models", {})
    name = method.model or models.get("default")
    if name not in hosted:
        raise ValueError(
            f"method {method.name!r} needs model {name!r}, but the service hosts "
            f"{', '.join(sorted(hosted)) or 'nothing'}"
        )
    modes = hosted[name].get("modes")
    if modes and method.mode and method.mode not in modes:
        raise ValueError(
            f"method {method.name!r} needs mode {method.mode!r}; model {name!r} "
            f"offers {', '.join(modes)}"
        )
    missing = [t for t in tasks if t not in known]
    if missing:
        raise ValueError(f"tasks {missing} are not in the service's ontology ({', '.join(known)})")
    return hosted[name]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class SpawnedServer:
    """The service in a subprocess (``cmd`` template, see ``DEFAULT_SERVER_CMD``), ready
    once ``GET /readyz`` answers 200; stopped (SIGTERM, then SIGKILL) on exit."""

    def __init__(
        self,
        cmd: str = DEFAULT_SERVER_CMD,
        *,
        env: Optional[dict] = None,
        host: str = "127.0.0.1",
        port: Optional[int] = None,
        log: Optional[Path] = None,
        timeout: float = 180.0,
    ):
        self.host, self.port = host, port or free_port()
        self.url = f"http://{host}:{self.port}"
        self.cmd = shlex.split(
            cmd.format(python=shlex.quote(sys.executable), host=host, port=self.port)
        )
        self.env = {**os.environ, **(env or {})}
        root = str(Path(__file__).resolve().parent.parent)
        self.env["PYTHONPATH"] = root + os.pathsep + self.env.get("PYTHONPATH", "")
        self.log = log
        self.timeout = timeout
        self.proc: Optional[subprocess.Popen] = None

    def __enter__(self) -> "SpawnedServer":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def start(self) -> None:
        import httpx

        out = open(self.log, "ab") if self.log else subprocess.DEVNULL
        self.proc = subprocess.Popen(
            self.cmd,
            # the service (and its planner workers) go when this process does, however it
            # ends (Linux: when the thread that called start() ends; the CLI's main thread)
            preexec_fn=die_with_parent if PDEATHSIG_WORKS else None,
            env=self.env,
            stdout=out,
            stderr=subprocess.STDOUT,
            cwd=str(Path(__file__).resolve().parent.parent),
        )
        deadline = time.monotonic() + self.timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(
                    f"the service exited with code {self.proc.returncode} before "
                    f"it was ready: {' '.join(self.cmd)}"
                    + (f" (log: {self.log})" if self.log else "")
                )
            try:
                if httpx.get(self.url + "/readyz", timeout=2.0).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.25)
        self.stop()
        raise TimeoutError(
            f"the service was not ready after {self.timeout:.0f} s: {' '.join(self.cmd)}"
        )

    def stop(self) -> None:
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.terminate()
        try:
            self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5)
