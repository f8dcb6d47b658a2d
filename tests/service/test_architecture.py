"""How the packages may import each other, read from the source (every import, also
those inside functions): the contract imports none of the others, the client only the
contract, and no package or module imports itself back through others."""
import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("client", "contract", "model", "service", "sim_harness")


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for f in (ROOT / pkg).rglob("*.py"):
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            mods[".".join(parts)] = f
    return mods


def _imports(mods: dict[str, Path]) -> dict[str, set[str]]:
    """module -> the modules of the five packages it imports."""
    def known(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    edges: dict[str, set[str]] = {}
    for mod, path in mods.items():
        here = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
        found = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    base = ".".join(here[:len(here) - node.level + 1] + ([base] if base else []))
                names = [f"{base}.{a.name}" for a in node.names]
            else:
                continue
            found |= {k for n in names if (k := known(n)) is not None and k != mod}
        edges[mod] = found
    return edges


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one member (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _package_graph(edges):
    pk: dict[str, set[str]] = {p: set() for p in PACKAGES}
    for mod, targets in edges.items():
        for t in targets:
            if t.split(".")[0] != mod.split(".")[0]:
                pk[mod.split(".")[0]].add(t.split(".")[0])
    return pk


def test_no_import_cycle_between_packages_or_modules():
    edges = _imports(_modules())
    assert _cycles(_package_graph(edges)) == []
    # A package's __init__ importing its own submodules is how it re-exports them.
    modules = {m: {t for t in ts if not t.startswith(m + ".")} for m, ts in edges.items()}
    assert _cycles(modules) == []


def test_the_contract_imports_no_other_package_and_the_client_only_the_contract():
    pk = _package_graph(_imports(_modules()))
    assert pk["contract"] == set()
    assert pk["client"] == {"contract"}


def test_the_limits_need_neither_pydantic_nor_numpy():
    code = ("import sys, contract.limits; "
            "sys.exit(bool({'pydantic', 'numpy'} & set(sys.modules)))")
    assert subprocess.run([sys.executable, "-c", code], cwd=ROOT).returncode == 0
