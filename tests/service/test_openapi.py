import json

from service.openapi import ROOT, openapi_text


def test_openapi_json_is_up_to_date():
    committed = (ROOT / "openapi.json").read_text()
    assert committed == openapi_text(), "openapi.json is stale: run `make openapi`"


def test_contract_has_the_design_routes_and_fields():
    spec = json.loads(openapi_text())
    for path in ("/grasp", "/v1/grasp", "/healthz", "/readyz", "/v1/models", "/v1/tasks",
                 "/metrics"):
        assert path in spec["paths"], path
    req = spec["components"]["schemas"]["GraspRequest"]["properties"]
    assert {"points", "points_b64", "task", "num_grasps", "refine", "return_affordance",
            "model", "mode"} <= set(req)
    grasp = spec["components"]["schemas"]["Grasp"]["properties"]
    assert {"pose", "width", "opening", "stability", "affordance", "score", "contact_angle",
            "refined", "collision_free", "inside", "base_transform"} <= set(grasp)
    codes = set(spec["paths"]["/v1/grasp"]["post"]["responses"])
    assert {"200", "401", "413", "415", "422", "503", "504"} <= codes
