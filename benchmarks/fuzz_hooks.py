"""Schemathesis hooks for ``fuzz.py`` (loaded through ``SCHEMATHESIS_HOOKS``).

A request's ``target`` selects points of *its own* cloud: whether ``indices`` lie in
range, a mask has one byte per point, or a box holds at least the minimum of points
depends on the cloud sent beside it, which JSON Schema cannot state. Generated targets
would be schema-valid yet refused (a false "schema-valid request rejected"), so the fuzz
leaves ``target`` out of the request schema it generates from; those cloud-dependent
422s are tested one by one in ``tests/service/test_scenes_api.py``.
"""
import schemathesis


@schemathesis.hook
def before_load_schema(ctx, raw_schema: dict) -> None:
    for schema in raw_schema.get("components", {}).get("schemas", {}).values():
        props = schema.get("properties", {})
        if "target" in props and "points" in props:
            del props["target"]
