"""The web viewer: ``GET /viewer`` on the service.

A single page (``viewer_static/index.html`` + ``viewer.js``) that reads a cloud file in the
browser (or fetches a bundled example), POSTs it to ``/v1/grasp`` and draws the cloud
coloured by the task affordance with the top grasps as Panda gripper outlines. It works
offline: the only third-party file is the plotly.js bundle that the Python ``plotly``
package ships, served from the installed package (never from a CDN).

Routes (none of them are part of the HTTP contract, so all are left out of openapi.json):

- ``GET /viewer``: the page. Query parameters preset the controls, e.g.
  ``/viewer?example=mug&task=handover&mode=random&num_grasps=5&autorun=1``.
- ``GET /viewer/examples``: the bundled example clouds, ``{"examples": [{"name", "file",
  "bytes"}]}``.
- ``GET /viewer/examples/{name}``: one example as ``{"name", "points": [[x, y, z], ...],
  "count"}`` (metres, the file's frame); 404 ``{"detail"}`` for a name not in the list.
- ``GET /viewer/static/{file}``: the page's assets and ``plotly.min.js``.
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
from fastapi import APIRouter, HTTPException
from fastapi.responses import FileResponse

from client.io import read_cloud

STATIC_DIR = Path(__file__).resolve().parent / "viewer_static"
# The bundled example clouds live at the repository root (README, viewer and tests share them).
EXAMPLES_DIR = Path(__file__).resolve().parent.parent / "examples"
EXAMPLE_SUFFIXES = (".ply", ".pcd", ".npy", ".xyz", ".txt", ".csv")
PLOTLY_JS = "plotly.min.js"

MEDIA_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".svg": "image/svg+xml",
    ".png": "image/png",
}

router = APIRouter(prefix="/viewer", include_in_schema=False)


def _examples() -> dict[str, Path]:
    """name (file stem) → path of every bundled example cloud; the only names served."""
    if not EXAMPLES_DIR.is_dir():
        return {}
    found: dict[str, Path] = {}
    for path in sorted(EXAMPLES_DIR.iterdir()):
        if path.is_file() and path.suffix.lower() in EXAMPLE_SUFFIXES:
            found.setdefault(path.stem, path)
    return found


@lru_cache(maxsize=1)
def plotly_js_path() -> Path | None:
    """The plotly.js bundle inside the installed ``plotly`` package, or None."""
    try:
        import plotly
    except ImportError:
        return None
    path = Path(plotly.__file__).resolve().parent / "package_data" / PLOTLY_JS
    return path if path.is_file() else None


def _static_files() -> dict[str, Path]:
    files = {p.name: p for p in STATIC_DIR.iterdir()
             if p.is_file() and p.suffix in MEDIA_TYPES} if STATIC_DIR.is_dir() else {}
    js = plotly_js_path()
    if js is not None:
        files[PLOTLY_JS] = js
    return files


def _file(path: Path, cache_s: int = 0) -> FileResponse:
    headers = {"Cache-Control": f"public, max-age={cache_s}" if cache_s else "no-cache"}
    return FileResponse(path, media_type=MEDIA_TYPES[path.suffix], headers=headers)


@router.get("")
async def page() -> FileResponse:
    return _file(STATIC_DIR / "index.html")


@router.get("/examples")
async def examples() -> dict:
    return {"examples": [{"name": name, "file": path.name, "bytes": path.stat().st_size}
                         for name, path in _examples().items()]}


@router.get("/examples/{name}")
async def example(name: str) -> dict:
    known = _examples()
    path = known.get(name)
    if path is None:
        raise HTTPException(404, f"no example cloud named {name!r}; known examples: "
                                 f"{', '.join(known) or '(none)'}")
    try:
        points = read_cloud(path)
    except ValueError as exc:
        raise HTTPException(500, f"example {name!r} cannot be read: {exc}") from None
    # 1 µm is far below the depth noise; it keeps the JSON about half as long.
    return {"name": name, "count": len(points),
            "points": np.round(points.astype(np.float64), 6).tolist()}


@router.get("/static/{name}")
async def static(name: str) -> FileResponse:
    files = _static_files()
    path = files.get(name)
    if path is None:
        if name == PLOTLY_JS:
            raise HTTPException(404, "plotly.min.js comes from the Python `plotly` package, "
                                     "which is not installed: pip install -c constraints.txt "
                                     "-e '.[serve]'")
        raise HTTPException(404, f"no viewer asset named {name!r}")
    # plotly.min.js only changes with the pinned package; the page's own files may change.
    return _file(path, cache_s=86400 if name == PLOTLY_JS else 0)
