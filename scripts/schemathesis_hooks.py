"""schemathesis hooks for scripts/schemathesis.sh: constraints across parameters.

JSON Schema states each parameter's own range, enum and pattern, and the OpenAPI document of
aquadepth states all of those exactly as the server checks them. A few rules tie two
parameters (or a parameter and a body part) together, which no OpenAPI construct can say;
each is written in the operation's description. Schema-valid ("positive") cases that break
one of those rules are not generated, so that a 400 for them is not reported as the server
refusing valid data. Negative cases are left alone: the server must still refuse them.
"""

import schemathesis

DEFAULT_MIN_DEPTH = 0.001


def _positive(case):
    meta = getattr(case, "meta", None)
    return meta is None or meta.generation.mode.is_positive


def _parts(case):
    body = case.body
    return set(body) if isinstance(body, dict) else set()


@schemathesis.hook
def filter_case(context, case):
    if not _positive(case) or case.operation.path != "/evaluate":
        return True
    query = case.query or {}
    parts = _parts(case)
    # max_depth must exceed min_depth (both are "> 0" on their own).
    if "max_depth" in query and query["max_depth"] <= query.get("min_depth", DEFAULT_MIN_DEPTH):
        return False
    # model, enhance and compare choose how the service predicts from `image`; with an
    # uploaded `prediction` there is nothing to predict.
    if "prediction" in parts and any(k in query for k in ("model", "enhance", "compare")):
        return False
    return True
