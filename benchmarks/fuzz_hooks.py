"""Schemathesis hooks for ``fuzz.py`` (loaded through ``SCHEMATHESIS_HOOKS``).

A request's ``target`` selects points of *its own* cloud: whether ``indices`` lie in
range, a mask has one byte per point, or a box holds at least the minimum of points
depends on the cloud sent beside it, which JSON Schema cannot state. Generated targets
would be schema-valid yet refused (a false "schema-valid request rejected"), so the fuzz
leaves ``target`` out of the request schema it generates from; those cloud-dependent
422s are tested one by one in ``tests/service/test_scenes_api.py``.

``gripper`` is left out for the same kind of reason: which names a service hosts is the
deployment's (``GET /v1/grippers``, ``IGSF_GRIPPERS``), and an inline description's parts
must fit together (the palm ends before the grasp centre, the fingers reach past it),
which the schema cannot state either; those 422s are tested in
``tests/service/test_app.py`` and ``tests/model/test_grippers.py``.
"""
import schemathesis


@schemathesis.hook
def before_load_schema(ctx, raw_schema: dict) -> None:
    for schema in raw_schema.get("components", {}).get("schemas", {}).values():
        props = schema.get("properties", {})
        if "target" in props and "points" in props:
            del props["target"]
            props.pop("gripper", None)
