"""Write the HTTP contract: ``python -m service.openapi [openapi.json]`` (``make openapi``).

The app is built without loading any weights (the schema does not depend on them).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def openapi_text() -> str:
    from .app import create_app
    from .settings import Settings

    app = create_app(Settings(random_init="compact", grpc_port=0), planners={})
    return json.dumps(app.openapi(), indent=2, sort_keys=True) + "\n"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    out = Path(argv[0]) if argv else ROOT / "openapi.json"
    out.write_text(openapi_text())
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
