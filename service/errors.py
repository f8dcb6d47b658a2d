"""Client-caused failures and how HTTP answers them: always JSON ``{"detail": "..."}``
whose detail names the field and says what would be right.

422 bad cloud / task / field, 413 body too large, 415 not JSON, 401 bad API key,
503 + Retry-After queue full (or a planner worker restarting), 504 deadline passed. A
failure that is the service's own (a planner bug) is a JSON 500 with its reason, and its
traceback goes to the server log. gRPC maps the same statuses onto its codes
(``service/grpc_server.py``).
"""
from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException


class ApiError(Exception):
    """A failure to report to the client: HTTP status, readable detail, extra headers."""

    def __init__(self, status: int, detail: str, headers: dict | None = None):
        super().__init__(detail)
        self.status, self.detail, self.headers = status, detail, headers or {}


def error_response(status: int, detail: str, headers: dict | None = None) -> JSONResponse:
    return JSONResponse({"detail": detail}, status_code=status, headers=headers)


def readable_errors(errors: list[dict]) -> str:
    """pydantic's errors as one line, ``field: reason; field: reason``. The contract's
    own checks of the whole body (``contract.schemas``) name their field themselves."""
    parts = []
    for e in errors:
        loc = ".".join(str(x) for x in e.get("loc", ()) if x != "body")
        msg = str(e.get("msg", "invalid"))
        if e.get("type") == "value_error":
            msg = msg.removeprefix("Value error, ")
            if not loc:  # a check of the whole body: its message says which field
                parts.append(msg)
                continue
        parts.append(f"{loc or 'body'}: {msg}")
    return "; ".join(parts) or "invalid request"


def validation_error(exc: ValidationError) -> ApiError:
    """A pydantic ``ValidationError`` (outside FastAPI's own body parsing) as a 422."""
    return ApiError(422, readable_errors(exc.errors()))


def install(app: FastAPI) -> None:
    """Answer every error of ``app`` as JSON ``{"detail"}``."""

    @app.exception_handler(ApiError)
    async def _api_error(request: Request, exc: ApiError):
        return error_response(exc.status, exc.detail, exc.headers)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError):
        return error_response(422, readable_errors(list(exc.errors())))

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException):
        if exc.status_code == 400:  # undecodable body: the same 422 as malformed JSON
            return error_response(422, "body: could not be parsed as UTF-8 JSON")
        return error_response(exc.status_code, str(exc.detail), getattr(exc, "headers", None))
