"""``igsf serve``: the HTTP service (uvicorn) and the gRPC endpoint, one process.

    igsf serve                                   # shipped weights, 127.0.0.1:8000, gRPC :50051
    igsf serve --host 0.0.0.0 --port 8080 --grpc-port 0     # no gRPC
    IGSF_API_KEY=secret igsf serve               # every setting also reads IGSF_* variables
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="igsf", description="IGSF grasp service")
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("serve", help="run the HTTP + gRPC service",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("--host", default=None, help="bind address (IGSF_HOST, default 127.0.0.1)")
    s.add_argument("--port", type=int, default=None, help="HTTP port (IGSF_PORT, default 8000)")
    s.add_argument("--grpc-port", type=int, default=None,
                   help="gRPC port, 0 disables (IGSF_GRPC_PORT, default 50051)")
    s.add_argument("--weights", type=Path, default=None, help="weights file (IGSF_WEIGHTS)")
    s.add_argument("--random-init", default=None, metavar="CONFIG",
                   help="serve a randomly initialised CONFIG instead of weights (demos, tests)")
    s.add_argument("--log-level", default="info")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    import uvicorn
    from pydantic import ValidationError

    from .app import create_app
    from .settings import Settings

    overrides = {k: v for k, v in {"host": args.host, "port": args.port,
                                   "grpc_port": args.grpc_port, "weights": args.weights,
                                   "random_init": args.random_init}.items() if v is not None}
    try:
        settings = Settings(**overrides)
    except ValidationError as exc:
        from .errors import readable_errors

        print(f"igsf serve: bad setting: {readable_errors(exc.errors())}", file=sys.stderr)
        return 2
    if settings.random_init is None and not Path(settings.weights).is_file():
        print(f"igsf serve: weights file {settings.weights} not found (set IGSF_WEIGHTS or "
              "--weights, or --random-init compact for a demo)", file=sys.stderr)
        return 2
    from model.weights import WeightsError, check_weights

    from .hosted import hosted_weights, planner_settings

    for name, path in hosted_weights(settings).items():  # card and sha256 before any worker
        try:
            card = check_weights(path)
            planner = planner_settings(card)
        except (WeightsError, ValueError) as exc:
            print(f"igsf serve: model {name!r}: {exc}", file=sys.stderr)
            return 2
        n = card.get("config", {}).get("encoder", {}).get("num_points")
        queries = planner.get("num_queries")
        if queries is not None and n is not None and queries > n:
            print(f"igsf serve: num_queries {queries} is more than model {name!r} sees "
                  f"({n} points per cloud; its card's \"planner\" section sets it)",
                  file=sys.stderr)
            return 2
    app = create_app(settings)
    uvicorn.run(app, host=settings.host, port=settings.port, log_level=args.log_level,
                timeout_graceful_shutdown=10)
    return 0


if __name__ == "__main__":
    sys.exit(main())
