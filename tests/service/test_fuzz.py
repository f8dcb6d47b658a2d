"""The short schemathesis run (the long one is `make fuzz`), with every check: the schema
states what the service enforces, so no schema-valid request is refused and no invalid
one accepted."""
import importlib.util
import shutil
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_contract_fuzz_finds_no_5xx_and_no_schema_violation():
    if shutil.which("st", path=str(Path(sys.executable).parent)) is None:
        pytest.skip("schemathesis is not installed (it comes with the dev extra)")
    spec = importlib.util.spec_from_file_location("fuzz", ROOT / "benchmarks" / "fuzz.py")
    fuzz = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fuzz)
    res = fuzz.fuzz(max_examples=15, seed=7)
    assert res["requests_generated"] and res["requests_generated"] > 50
    assert res["passed"], "\n".join(res["tail"])
