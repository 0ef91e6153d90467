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


DEPTH_ONLY = ("align", "min_depth", "max_depth", "pred_convention", "model", "gt_scale", "pred_scale")
POINTS_QUERY = ("points_frame", "points_method")


def _compare_repeats(query):
    names = [n.strip(" \t\n\f\r") for n in str(query.get("compare", "")).split(",")]
    names = [n for n in names if n]
    return len(names) != len(set(names))


def _evaluate_ok(query, parts):
    # A method may appear once in `compare` (a pattern cannot forbid repeats).
    if _compare_repeats(query):
        return False
    if query.get("kind") == "enhance":
        # The enhancement shape ({image, reference?}) and no depth-only parameter.
        return "ground_truth" not in parts and not any(k in query for k in DEPTH_ONLY + POINTS_QUERY)
    if "ground_truth" not in parts:
        return False
    # max_depth must exceed min_depth (each is only "> 0" on its own).
    if "max_depth" in query:
        try:
            if float(query["max_depth"]) <= float(query.get("min_depth", DEFAULT_MIN_DEPTH)):
                return False
        except (TypeError, ValueError):
            pass
    # model, enhance and compare choose how the service predicts from `image`; with an
    # uploaded `prediction` there is nothing to predict.
    if "prediction" in parts and any(k in query for k in ("model", "enhance", "compare")):
        return False
    # points_frame and points_method describe a `points` part.
    if "points" not in parts and any(k in query for k in POINTS_QUERY):
        return False
    return True


@schemathesis.hook
def filter_case(context, case):
    if not _positive(case):
        return True
    query = case.query or {}
    parts = _parts(case)
    if case.operation.path == "/evaluate":
        return _evaluate_ok(query, parts)
    if case.operation.path == "/depth":
        # points_frame and points_method describe a `points` part of a multipart body.
        return "points" in parts or not any(k in query for k in POINTS_QUERY)
    return True
