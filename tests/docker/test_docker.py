"""The Docker packaging (docker/), checked without a Docker engine.

What a build would trip over is checked here instead: every path the Dockerfiles copy
exists and is sent (not .dockerignore'd), they install what CI installs with the same pins,
the images run as a non-root user with the health check, ports and settings the service
really has, the command they start is the real entry point (started here from .venv with
the image's environment), and the compose files point at real paths, stages and flags.
"""
from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import sysconfig
import time
import urllib.error
import urllib.parse
import urllib.request
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
DOCKER = ROOT / "docker"
DOCKERFILES = {"cpu": DOCKER / "Dockerfile", "cuda": DOCKER / "Dockerfile.cuda"}
COMPOSE = DOCKER / "compose.yaml"
COMPOSE_CUDA = DOCKER / "compose.cuda.yaml"
SCRIPTS = Path(sysconfig.get_path("scripts"))
# The ENV of the image that only makes sense inside it (the venv's PATH) or that the test
# sets itself (a loopback address and free ports).
NOT_APPLIED = {"PATH", "VIRTUAL_ENV", "IGSF_HOST", "IGSF_PORT", "IGSF_GRPC_PORT"}


# --------------------------------------------------------------------------- a Dockerfile parser
@dataclass
class Instruction:
    keyword: str  # upper case: FROM, RUN, COPY, ...
    args: str  # the rest of the logical line, continuations joined
    line: int  # 1-based line where it starts


@dataclass
class Stage:
    name: str
    base: str
    instructions: list[Instruction] = field(default_factory=list)

    def all(self, keyword: str) -> list[Instruction]:
        return [i for i in self.instructions if i.keyword == keyword]

    def args(self) -> dict[str, str]:
        """ARG defaults visible in this stage (a bare ``ARG X`` takes the global default)."""
        return {k: v for i in self.all("ARG") for k, v in [_arg(i.args)]}


@dataclass
class Dockerfile:
    path: Path
    global_args: dict[str, str]
    stages: list[Stage]

    def stage(self, name: str) -> Stage:
        for s in self.stages:
            if s.name == name:
                return s
        raise KeyError(f"{self.path.name} has no stage {name!r}")

    @property
    def final(self) -> Stage:
        return self.stages[-1]

    def stage_args(self, stage: Stage) -> dict[str, str]:
        out = {}
        for i in stage.all("ARG"):
            k, v = _arg(i.args)
            out[k] = v if v is not None else self.global_args.get(k, "")
        return out


def _arg(text: str) -> tuple[str, str | None]:
    k, eq, v = text.strip().partition("=")
    return k.strip(), (_unquote(v) if eq else None)


def _unquote(v: str) -> str:
    v = v.strip()
    return v[1:-1] if len(v) >= 2 and v[0] == v[-1] and v[0] in "\"'" else v


def logical_lines(text: str) -> list[tuple[int, str]]:
    """Instructions as (first line, text): comment lines dropped (also inside a
    continuation, as Docker does), lines ending in a backslash joined."""
    out, buf, start = [], [], 0
    for n, raw in enumerate(text.splitlines(), 1):
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        if not buf:
            start = n
        if s.endswith("\\"):
            buf.append(s[:-1].strip())
            continue
        buf.append(s)
        out.append((start, " ".join(buf)))
        buf = []
    assert not buf, "the file ends inside a line continuation"
    return out


def parse_dockerfile(path: Path) -> Dockerfile:
    global_args: dict[str, str] = {}
    stages: list[Stage] = []
    for line, text in logical_lines(path.read_text()):
        keyword, _, rest = text.partition(" ")
        ins = Instruction(keyword.upper(), rest.strip(), line)
        if ins.keyword == "FROM":
            words = ins.args.split()
            words = [w for w in words if not w.startswith("--platform")]
            name = words[2] if len(words) >= 3 and words[1].lower() == "as" else str(len(stages))
            stages.append(Stage(name=name, base=words[0]))
        elif not stages:
            assert ins.keyword == "ARG", f"{path.name}:{line}: only ARG may precede FROM"
            k, v = _arg(ins.args)
            global_args[k] = v or ""
        else:
            stages[-1].instructions.append(ins)
    return Dockerfile(path, global_args, stages)


def exec_form(text: str) -> list[str]:
    """A JSON-array (exec form) argument list; the shell form is refused: without a shell
    in front, signals reach the process and the argv is exactly what is written."""
    assert text.startswith("["), f"not the exec (JSON) form: {text!r}"
    argv = json.loads(text)
    assert isinstance(argv, list) and all(isinstance(a, str) for a in argv)
    return argv


def split_flags(text: str) -> tuple[dict[str, str], str]:
    """``--from=x --chown=y rest`` -> ({"from": "x", "chown": "y"}, "rest")."""
    flags = {}
    while text.startswith("--"):
        word, _, text = text.partition(" ")
        k, _, v = word[2:].partition("=")
        flags[k] = v
        text = text.lstrip()
    return flags, text


def copy_sources(ins: Instruction) -> tuple[dict[str, str], list[str], str]:
    flags, rest = split_flags(ins.args)
    words = json.loads(rest) if rest.startswith("[") else shlex.split(rest)
    assert len(words) >= 2, f"line {ins.line}: COPY needs a source and a destination"
    return flags, words[:-1], words[-1]


def env_of(stage: Stage) -> dict[str, str]:
    env = {}
    for ins in stage.all("ENV"):
        words = shlex.split(ins.args)
        if words and "=" not in words[0]:  # legacy `ENV KEY value`
            env[words[0]] = " ".join(words[1:])
            continue
        for w in words:
            k, _, v = w.partition("=")
            env[k] = v
    return env


def healthcheck_of(stage: Stage) -> tuple[dict[str, str], list[str]]:
    (ins,) = stage.all("HEALTHCHECK")
    flags, rest = split_flags(ins.args)
    kind, _, argv = rest.partition(" ")
    assert kind.upper() == "CMD", f"HEALTHCHECK {kind}: expected CMD"
    return flags, exec_form(argv.strip())


def command_of(stage: Stage) -> list[str]:
    """ENTRYPOINT + CMD, as Docker runs them."""
    entry = stage.all("ENTRYPOINT")
    cmd = stage.all("CMD")
    argv = exec_form(entry[-1].args) if entry else []
    return argv + (exec_form(cmd[-1].args) if cmd else [])


_SHELL_VAR = re.compile(r"\$\{(\w+)(?::([+-])([^{}]*))?\}|\$(\w+)")


def expand(text: str, values: dict[str, str]) -> str:
    """The shell's ${V}, $V, ${V:-word}, ${V:+word} (innermost first), for ARG values in
    RUN lines and for compose's interpolation of variables the test leaves unset."""
    def one(m: re.Match) -> str:
        name = m.group(1) or m.group(4)
        value = values.get(name, "")
        if m.group(2) == "-":
            return value or m.group(3)
        if m.group(2) == "+":
            return m.group(3) if value else ""
        return value

    while True:
        new = _SHELL_VAR.sub(one, text)
        if new == text:
            return new
        text = new


@dataclass
class PipInstall:
    options: list[str]  # everything but -c, -e and the target
    constraints: str | None
    editable: bool
    target: str  # e.g. ".[serve]" or "pip"

    @property
    def extras(self) -> set[str]:
        m = re.fullmatch(r"\.\[([\w,\- ]*)\]", self.target)
        return {e.strip() for e in m.group(1).split(",")} if m else set()


def parse_pip(words: list[str]) -> PipInstall:
    i = words.index("install")
    rest = words[i + 1:]
    options, targets, constraints, editable = [], [], None, False
    it = iter(rest)
    for w in it:
        if w in ("-c", "--constraint"):
            constraints = next(it)
        elif w in ("-e", "--editable"):
            editable = True
            targets.append(next(it))
        elif w in ("--extra-index-url", "--index-url", "-i"):
            options += [w, next(it)]
        elif w.startswith("-"):
            options.append(w)
        else:
            targets.append(w)
    assert len(targets) == 1, f"one thing per pip install, got {targets}"
    return PipInstall(options, constraints, editable, targets[0])


def pip_installs(df: Dockerfile, stage: Stage) -> list[PipInstall]:
    values = df.stage_args(stage)
    out = []
    for ins in stage.all("RUN"):
        _, command = split_flags(ins.args)
        for part in re.split(r"&&|;", expand(command, values)):
            words = shlex.split(part)
            if "pip" in words and "install" in words:
                out.append(parse_pip(words[words.index("pip"):]))
    return out


def makefile_pip_install() -> PipInstall:
    """The pinned install line of the Makefile's .venv bootstrap, the one CI runs."""
    lines = [ln for ln in (ROOT / "Makefile").read_text().splitlines()
             if "pip install" in ln and "-c constraints.txt" in ln and "$(BIN)/" in ln]
    assert len(lines) == 1, lines
    words = shlex.split(lines[0].strip())
    words[words.index("install") - 1] = "pip"  # `$(BIN)/python -m pip install`
    return parse_pip(words[words.index("pip"):])


# --------------------------------------------------------------------------- .dockerignore
def dockerignore_patterns() -> list[tuple[bool, re.Pattern]]:
    out = []
    for raw in (ROOT / ".dockerignore").read_text().splitlines():
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        keep = s.startswith("!")
        s = s.lstrip("!").strip().lstrip("/").rstrip("/")
        rx = ""
        i = 0
        while i < len(s):
            if s.startswith("**/", i):
                rx, i = rx + "(?:.*/)?", i + 3
            elif s.startswith("**", i):
                rx, i = rx + ".*", i + 2
            elif s[i] == "*":
                rx, i = rx + "[^/]*", i + 1
            elif s[i] == "?":
                rx, i = rx + "[^/]", i + 1
            elif s[i] == "[":
                j = s.index("]", i)
                rx, i = rx + s[i:j + 1], j + 1
            else:
                rx, i = rx + re.escape(s[i]), i + 1
        out.append((keep, re.compile(rx)))
    return out


def ignored(rel: str, patterns) -> bool:
    """Docker's rule: the last matching pattern decides; a pattern that matches a folder
    excludes everything in it."""
    parts = rel.strip("/").split("/")
    prefixes = ["/".join(parts[:n]) for n in range(1, len(parts) + 1)]
    result = False
    for keep, rx in patterns:
        if any(rx.fullmatch(p) for p in prefixes):
            result = not keep
    return result


# --------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module", params=sorted(DOCKERFILES))
def dockerfile(request) -> Dockerfile:
    return parse_dockerfile(DOCKERFILES[request.param])


@pytest.fixture(scope="module")
def cpu() -> Dockerfile:
    return parse_dockerfile(DOCKERFILES["cpu"])


def load_compose(*paths: Path) -> dict:
    """The compose files merged the simple way compose does for these two (mappings merge,
    the later file wins), with ${VAR:-default} resolved to the defaults."""
    def interpolate(x):
        if isinstance(x, str):
            return expand(x, {})
        if isinstance(x, list):
            return [interpolate(v) for v in x]
        if isinstance(x, dict):
            return {k: interpolate(v) for k, v in x.items()}
        return x

    def merge(a, b):
        if isinstance(a, dict) and isinstance(b, dict):
            return {**a, **{k: merge(a[k], v) if k in a else v for k, v in b.items()}}
        return b

    out: dict = {}
    for p in paths:
        out = merge(out, interpolate(yaml.safe_load(p.read_text())))
    return out


@pytest.fixture(scope="module")
def compose() -> dict:
    return load_compose(COMPOSE)


def settings_defaults():
    from service.settings import Settings

    return Settings.model_fields


def check_igsf_env(env: dict[str, str], where: str) -> None:
    """Every IGSF_* variable is a real setting and has a value Settings accepts."""
    from service.settings import Settings

    fields = settings_defaults()
    values = {}
    for k, v in env.items():
        if not k.startswith("IGSF_"):
            continue
        name = k[len("IGSF_"):].lower()
        assert name in fields, f"{where}: {k} is not a setting of service/settings.py"
        values[name] = v
    Settings(_env_file=None, **values)  # raises on a bad value


# --------------------------------------------------------------------------- Dockerfiles
def test_parser_joins_continuations_and_drops_comments(tmp_path):
    p = tmp_path / "Dockerfile"
    p.write_text("ARG A=1\nFROM x:1 AS one\n# c\nRUN a \\\n    # inside\n    && b\n"
                 "COPY --from=one /x /y\nFROM one\nENV K=v L=\"w z\"\n")
    df = parse_dockerfile(p)
    assert df.global_args == {"A": "1"}
    assert [s.name for s in df.stages] == ["one", "1"] and df.stages[1].base == "one"
    (run,) = df.stages[0].all("RUN")
    assert run.args == "a && b" and run.line == 4
    assert copy_sources(df.stages[0].all("COPY")[0]) == ({"from": "one"}, ["/x"], "/y")
    assert env_of(df.stages[1]) == {"K": "v", "L": "w z"}
    assert expand('${V:+--x "${V}"} ${W:-d} $V', {"V": "u"}) == '--x "u" d u'
    assert expand("${V:+--x ${V}}", {}) == ""


def test_every_copied_path_exists_and_is_sent(dockerfile):
    patterns = dockerignore_patterns()
    names = [s.name for s in dockerfile.stages]
    for n, stage in enumerate(dockerfile.stages):
        for ins in stage.all("COPY") + stage.all("ADD"):
            flags, sources, _ = copy_sources(ins)
            if "from" in flags:  # a stage of this file, defined above
                assert flags["from"] in names[:n], \
                    f"{dockerfile.path.name}:{ins.line}: no earlier stage {flags['from']!r}"
                continue
            for src in sources:
                assert not re.search(r"[*?\[]|^https?://", src), f"line {ins.line}: {src}"
                path = ROOT / src
                assert path.exists(), f"{dockerfile.path.name}:{ins.line}: {src} is not in the repo"
                files = [path] if path.is_file() else [
                    f for f in path.rglob("*")
                    if f.is_file() and "__pycache__" not in f.parts]
                assert files, f"{dockerfile.path.name}:{ins.line}: {src} is empty"
                for f in files:
                    rel = f.relative_to(ROOT).as_posix()
                    assert not ignored(rel, patterns), \
                        f"{rel} (COPY at {dockerfile.path.name}:{ins.line}) is in .dockerignore"


def test_the_images_carry_every_package_the_service_imports(dockerfile):
    """The builder's stand-in packages are pyproject's, and every runtime stage copies the
    packages ``igsf serve`` imports (the harness also its own)."""
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    include = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "packages"]["find"]["include"]
    packages = {p.rstrip("*") for p in include}
    builder = " ".join(i.args for i in dockerfile.stage("builder").all("RUN"))
    for pkg in packages:
        assert f"{pkg}/__init__.py" in builder, f"the builder stage makes no {pkg}/ stand-in"
    for stage in runtime_stages(dockerfile):
        copied = {copy_sources(i)[1][0].rstrip("/") for i in stage.all("COPY")
                  if "from" not in copy_sources(i)[0]}
        need = packages - {"sim_harness"} if stage.name == "service" else packages
        assert need <= copied, f"{stage.name}: does not copy {sorted(need - copied)}"


def test_shipped_weights_are_there_for_the_image():
    # The images copy model/ and refuse to build without these (the RUN check in the
    # service stage), so they are what the image serves by default.
    missing = [f for f in ("igsf_compact.safetensors", "igsf_compact.json")
               if not (ROOT / "model" / "weights" / f).is_file()]
    if missing:
        pytest.skip(f"model/weights/ lacks {missing}: `docker build` fails until they ship")
    # the files the shipped card names (its crop judgement) ship and are checked too
    import json

    card = json.loads((ROOT / "model" / "weights" / "igsf_compact.json").read_text())
    named = [card["planner"]["crop_judge"]] if card.get("planner", {}).get("crop_judge") else []
    from model.reach import ROBOTS

    named += list(ROBOTS.values())  # the request's `reach` loads these
    for name in named:
        for f in (name, name.replace(".safetensors", ".json")):
            assert (ROOT / "model" / "weights" / f).is_file(), f
    for df in DOCKERFILES.values():
        text = df.read_text()
        assert "model/weights/$f" in text and "igsf_compact.safetensors" in text
        for name in named:
            assert name in text and name.replace(".safetensors", ".json") in text, df


def test_the_weights_check_in_the_image_names_the_files_the_service_loads(dockerfile):
    from service.settings import DEFAULT_WEIGHTS

    # In the image the code sits at /app (WORKDIR), so DEFAULT_WEIGHTS is
    # /app/model/weights/<name>; the RUN check looks for that file and its card.
    (workdir,) = {i.args for i in dockerfile.stages[0].all("WORKDIR")}
    assert workdir == "/app"
    runs = " ".join(i.args for i in dockerfile.final.all("RUN"))
    assert DEFAULT_WEIGHTS.relative_to(ROOT).parent.as_posix() + "/$f" in runs
    assert DEFAULT_WEIGHTS.name in runs and DEFAULT_WEIGHTS.with_suffix(".json").name in runs
    assert "IGSF_WEIGHTS" not in env_of(dockerfile.final)  # the default is the shipped file


def test_install_is_the_pinned_one_ci_runs(dockerfile):
    ci = makefile_pip_install()
    assert ci.constraints == "constraints.txt" and ci.editable and ci.target.startswith(".[")
    projects = []
    for stage in dockerfile.stages:
        for pip in pip_installs(dockerfile, stage):
            if pip.target == "pip":  # the Makefile upgrades pip first, too
                assert pip.options == ["--upgrade"], pip
                continue
            projects.append((stage.name, pip))
            assert pip.constraints == ci.constraints, f"{stage.name}: {pip}"
            assert pip.editable == ci.editable and pip.target.split("[")[0] == "."
            assert pip.extras and pip.extras <= ci.extras, \
                f"{stage.name}: extras {pip.extras} are not a subset of CI's {ci.extras}"
            # Only the source of torch's wheel may differ from CI, and only to PyTorch's index.
            extra = [o for o in pip.options if o not in ci.options]
            assert len(extra) % 2 == 0 and set(extra[::2]) <= {"--extra-index-url"}, \
                f"{stage.name}: options CI does not use: {extra}"
            for url in extra[1::2]:
                assert url.startswith("https://download.pytorch.org/whl/"), url
    service_venv = venv_stage(dockerfile, dockerfile.final)
    assert any(s == service_venv and "serve" in p.extras for s, p in projects), projects


def test_torch_comes_from_the_right_index():
    cpu = parse_dockerfile(DOCKERFILES["cpu"])
    cuda = parse_dockerfile(DOCKERFILES["cuda"])
    (cpu_pip,) = [p for p in pip_installs(cpu, cpu.stage("builder")) if p.target != "pip"]
    assert cpu_pip.options == ["--extra-index-url", "https://download.pytorch.org/whl/cpu"]
    (cuda_pip,) = [p for p in pip_installs(cuda, cuda.stage("builder")) if p.target != "pip"]
    assert cuda_pip.options == []  # PyPI's torch: the CUDA build
    assert "torch==2.13.0" in (ROOT / "constraints.txt").read_text().split()


def venv_stage(df: Dockerfile, stage: Stage) -> str:
    (src,) = [copy_sources(i)[0]["from"] for i in stage.all("COPY")
              if copy_sources(i)[0].get("from") and copy_sources(i)[1] == ["/opt/venv"]]
    return src


def runtime_stages(df: Dockerfile) -> list[Stage]:
    return [s for s in df.stages if s.all("ENTRYPOINT")]


def test_runtime_stages_are_small_and_run_as_a_user(dockerfile):
    assert dockerfile.final.name == "service" and dockerfile.final.all("ENTRYPOINT")
    for stage in runtime_stages(dockerfile):
        users = stage.all("USER")
        assert users, f"{stage.name}: no USER, the container would run as root"
        user = users[-1].args.split(":")[0]
        assert user not in ("root", "0"), f"{stage.name}: USER {user}"
        # The user exists in the stage's ancestry (useradd in base).
        chain = ancestry(dockerfile, stage)
        assert any("useradd" in i.args and user in i.args for s in chain for i in s.all("RUN"))
        # No compilers, package managers or pip runs in what ships: only the venv is copied.
        for ins in stage.all("RUN"):
            for bad in ("pip", "apt-get", "gcc", "build-essential"):
                assert bad not in ins.args.split(), f"{stage.name}:{ins.line}: {bad}"
        assert venv_stage(dockerfile, stage).endswith("builder")
        # FROM the slim Python base, through stages of this file.
        root = chain[-1].base
        image = expand(root, dockerfile.global_args)
        assert re.fullmatch(r"python:3\.11-slim(-\w+)?", image), image
    # The builder keeps pip's cache in a BuildKit cache mount, never in a layer.
    for stage in dockerfile.stages:
        for ins in stage.all("RUN"):
            if "pip install" in ins.args and "--upgrade pip" not in ins.args.split("&&")[-1]:
                flags, _ = split_flags(ins.args)
                assert flags.get("mount", "").startswith("type=cache"), ins


def ancestry(df: Dockerfile, stage: Stage) -> list[Stage]:
    chain = [stage]
    names = {s.name: s for s in df.stages}
    while chain[-1].base in names:
        chain.append(names[chain[-1].base])
    return chain


def test_ports_settings_and_healthcheck(dockerfile):
    final = dockerfile.final
    fields = settings_defaults()
    exposed = {int(p.split("/")[0]) for i in final.all("EXPOSE") for p in i.args.split()}
    assert exposed == {8000, 50051} == {fields["port"].default, fields["grpc_port"].default}
    env = env_of(final)
    assert env["IGSF_HOST"] == "0.0.0.0"  # reachable through the published ports
    assert {int(env["IGSF_PORT"]), int(env["IGSF_GRPC_PORT"])} == exposed
    assert int(env["IGSF_TORCH_THREADS"]) >= 1
    assert env["IGSF_DEVICE"] == ("cuda" if dockerfile.path.name.endswith("cuda") else "cpu")
    check_igsf_env(env, dockerfile.path.name)
    flags, argv = healthcheck_of(final)
    assert argv[0] == "python" and "/healthz" in " ".join(argv)
    assert {"interval", "timeout", "start-period", "retries"} <= set(flags)


def test_the_image_command_is_a_console_script(dockerfile):
    argv = command_of(dockerfile.final)
    scripts = {e.name: e.value for e in entry_points(group="console_scripts")}
    assert argv[:2] == ["igsf", "serve"] and scripts.get(argv[0]) == "service.cli:main"
    exe = SCRIPTS / argv[0]
    assert exe.is_file(), f"{exe} is not installed (make setup)"
    out = subprocess.run([str(exe), *argv[1:], "--help"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert "--grpc-port" in out.stdout and "IGSF_" in out.stdout


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_healthcheck(argv: list[str], port: int) -> int:
    env = {**os.environ, "IGSF_PORT": str(port)}
    cmd = [sys.executable if argv[0] == "python" else argv[0], *argv[1:]]
    return subprocess.run(cmd, env=env, capture_output=True, timeout=30).returncode


@pytest.mark.slow
def test_the_image_command_serves_with_the_image_environment(cpu, tmp_path):
    """`igsf serve` as the image starts it (ENTRYPOINT + CMD, the image's ENV), on loopback
    with a random-init model: ready, healthy by the image's own health check, gRPC bound,
    and a clean exit on SIGTERM (what `docker stop` sends)."""
    final = cpu.final
    env = {k: v for k, v in os.environ.items() if not k.startswith("IGSF_")}
    env.update({k: v for k, v in env_of(final).items() if k not in NOT_APPLIED})
    http, grpc = free_port(), free_port()
    argv = command_of(final)
    cmd = [str(SCRIPTS / argv[0]), *argv[1:], "--random-init", "compact",
           "--host", "127.0.0.1", "--port", str(http), "--grpc-port", str(grpc)]
    log = tmp_path / "serve.log"
    # cwd: an empty folder, like the image's /app without a .env file.
    with open(log, "w") as fh:
        proc = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=fh, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 90  # torch import and warm-up on a busy machine
        ready = None
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{http}/readyz", timeout=2) as r:
                    ready = json.loads(r.read())
                    break
            except (urllib.error.URLError, ConnectionError, TimeoutError):
                time.sleep(0.5)
        assert ready is not None, f"not ready (exit {proc.poll()}):\n{log.read_text()[-3000:]}"
        assert ready["status"] == "ready" and ready["models"] == ["igsf"]

        _, health = healthcheck_of(final)
        assert run_healthcheck(health, http) == 0
        with socket.create_connection(("127.0.0.1", grpc), timeout=5):
            pass

        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=30)
        # uvicorn shuts down gracefully, then re-raises the signal it caught, so a clean
        # stop ends with SIGTERM's status (docker: exit 143), an error with 1.
        text = log.read_text()
        assert code in (0, -signal.SIGTERM), text[-3000:]
        assert "Application shutdown complete" in text and "Traceback" not in text, text[-3000:]
        assert run_healthcheck(health, http) != 0  # and the check notices it is gone
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


# --------------------------------------------------------------------------- compose
def test_compose_builds_real_files_and_stages(compose):
    for name, svc in compose["services"].items():
        build = svc["build"]
        context = (DOCKER / build["context"]).resolve()
        assert context == ROOT, f"{name}: build context {context}"
        df = parse_dockerfile(context / build["dockerfile"])
        if "target" in build:
            df.stage(build["target"])
        declared = set(df.global_args) | {k for s in df.stages for k in s.args()}
        assert set(build.get("args", {})) <= declared, f"{name}: {build.get('args')}"
    assert compose["services"]["harness"]["build"]["target"] == "harness"


def container_ports(svc: dict) -> set[int]:
    out = set()
    for p in svc["ports"]:
        host, _, container = str(p).rpartition(":")
        out.add(int(container.split("/")[0]))
    return out


def test_compose_service_matches_the_image(compose, cpu):
    svc = compose["services"]["igsf"]
    exposed = {int(p) for i in cpu.final.all("EXPOSE") for p in i.args.split()}
    assert container_ports(svc) == exposed
    check_igsf_env({k: str(v) for k, v in svc.get("environment", {}).items()}, "compose")
    _, health = healthcheck_of(cpu.final)
    assert svc["healthcheck"]["test"] == ["CMD", *health]


def test_compose_volumes_point_at_real_paths(compose):
    named = set(compose.get("volumes") or {})
    for name, svc in compose["services"].items():
        for v in svc.get("volumes", []):
            host, container = v.split(":")[:2]
            if host.startswith((".", "/")):
                assert (DOCKER / host).resolve().is_dir(), f"{name}: {host} does not exist"
            else:
                assert host in named, f"{name}: volume {host} is not declared"
            assert container.startswith("/")


def test_compose_harness_command_is_accepted_by_the_harness(compose, cpu):
    from sim_harness.cli import build_parser

    svc = compose["services"]["harness"]
    assert "harness" in svc["profiles"]
    assert svc["depends_on"]["igsf"]["condition"] == "service_healthy"
    entry = command_of(cpu.stage("harness"))
    assert entry[0] == "igsf-harness" and (SCRIPTS / "igsf-harness").is_file()
    argv = [str(a) for a in svc["command"]]
    args = build_parser().parse_args(argv)
    assert args.cmd == "run"
    url = urllib.parse.urlsplit(args.server)
    assert url.hostname == "igsf" and url.port in container_ports(compose["services"]["igsf"])
    mounts = [v.split(":")[1] for v in svc["volumes"]]
    for path in (args.out, args.cache):
        assert any(Path(path).is_relative_to(m) for m in mounts), f"{path} is not on a volume"
    harness_env = env_of(cpu.stage("harness"))
    assert harness_env["IGSF_TEST_OBJECTS"] == str(args.cache)
    assert args.api_key == ""  # IGSF_API_KEY unset: the harness sends no key


def test_compose_cuda_override():
    merged = load_compose(COMPOSE, COMPOSE_CUDA)
    svc = merged["services"]["igsf"]
    assert (ROOT / svc["build"]["dockerfile"]).is_file()
    df = parse_dockerfile(ROOT / svc["build"]["dockerfile"])
    assert env_of(df.final)["IGSF_DEVICE"] == svc["environment"]["IGSF_DEVICE"] == "cuda"
    check_igsf_env({k: str(v) for k, v in svc["environment"].items()}, "compose.cuda")
    (dev,) = svc["deploy"]["resources"]["reservations"]["devices"]
    assert dev["driver"] == "nvidia" and "gpu" in dev["capabilities"]
    # Everything else is the CPU service's, including the health check command.
    assert svc["healthcheck"]["test"] == ["CMD", *healthcheck_of(df.final)[1]]


def docker_compose_v2() -> list[str] | None:
    if shutil.which("docker") and subprocess.run(
            ["docker", "compose", "version"], capture_output=True).returncode == 0:
        return ["docker", "compose"]
    return None


def test_compose_config_validates_when_compose_is_installed():
    cmd = docker_compose_v2()
    if cmd is None:
        pytest.skip("docker compose (v2) is not installed; the YAML checks above stand in")
    for files in ([COMPOSE], [COMPOSE, COMPOSE_CUDA]):
        args = [a for f in files for a in ("-f", str(f))]
        out = subprocess.run([*cmd, *args, "--profile", "harness", "config", "--quiet"],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr


# --------------------------------------------------------------------------- the rest
def test_dockerignore_keeps_the_context_small_but_complete():
    patterns = dockerignore_patterns()
    for rel in (".venv/bin/python", "data/test/mug_000001/object.json", "runs/x", "logs/a.log",
                ".git/HEAD", ".env", "igsf.egg-info/PKG-INFO", "model/__pycache__/a.pyc",
                "docker/results/igsf/trials.jsonl", ".pytest_cache/v"):
        assert ignored(rel, patterns), f"{rel} would be sent to docker build"
    for rel in ("model/data/__init__.py", "model/weights/igsf_compact.safetensors",
                "model/ontology.json", "service/app.py", "constraints.txt", "pyproject.toml",
                "README.md", "examples/mug.ply"):
        assert not ignored(rel, patterns), f"{rel} is needed by the build"


def test_make_targets_build_and_run_the_images():
    if not shutil.which("make"):
        pytest.skip("make is not installed")

    def dry(*args: str) -> list[str]:
        out = subprocess.run(["make", "-s", "-n", *args], cwd=ROOT, capture_output=True,
                             text=True, timeout=30, check=True)
        return shlex.split(out.stdout.strip())

    for extra, dockerfile, image in (((), "docker/Dockerfile", "igsf:cpu"),
                                     (("DOCKERFILE=docker/Dockerfile.cuda", "IMAGE=igsf:cuda"),
                                      "docker/Dockerfile.cuda", "igsf:cuda")):
        build = dry("docker-build", *extra)
        assert build[:2] == ["docker", "build"] and build[-1] == "."
        assert build[build.index("-f") + 1] == dockerfile and (ROOT / dockerfile).is_file()
        assert build[build.index("-t") + 1] == image
    run = dry("docker-run")
    published = {int(run[i + 1].split(":")[1]) for i, w in enumerate(run) if w == "-p"}
    assert published == {8000, 50051} and run[-1] == "igsf:cpu"


@pytest.mark.slow
def test_docker_build_when_an_engine_runs():
    if not shutil.which("docker"):
        pytest.skip("no docker CLI")
    if subprocess.run(["docker", "info"], capture_output=True, timeout=30).returncode != 0:
        pytest.skip("no Docker engine answers `docker info`")
    if os.environ.get("IGSF_TEST_DOCKER_BUILD") != "1":
        pytest.skip("a Docker engine runs; set IGSF_TEST_DOCKER_BUILD=1 to build the image "
                    "(minutes, downloads torch)")
    out = subprocess.run(["docker", "build", "-f", str(DOCKERFILES["cpu"]), "-t",
                          "igsf:test", str(ROOT)], capture_output=True, text=True, timeout=3600)
    assert out.returncode == 0, out.stderr[-3000:]
