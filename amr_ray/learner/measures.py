"""The per-trial evaluation measures, from evaluation records (standard library only).

Shared by the learner (what a trial reports, what the GA selects on) and the results
writer (what the trials/ row says), so both get the same bits from the same records: every
sum is `math.fsum`, exact whatever the order.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any


def _point_and_return(r: Any) -> tuple[int, float]:
    if isinstance(r, Mapping):
        ret = r.get("return")
        return int(r["eval_index"]), math.nan if ret is None else float(ret)
    return int(r.eval_index), float(r.ret)


def point_means(records: Iterable[Any]) -> list[float]:
    """Mean return of each evaluation point, in eval_index order. A record is an
    `EvalRecord` or its dict form (`eval_index`, `return`, ...)."""
    by_point: dict[int, list[float]] = {}
    for r in records:
        idx, ret = _point_and_return(r)
        by_point.setdefault(idx, []).append(ret)
    return [math.fsum(v) / len(v) for _, v in sorted(by_point.items())]


def eval_final(records: Iterable[Any]) -> float:
    """Mean return of the last evaluation point; NaN without evaluations."""
    means = point_means(records)
    return means[-1] if means else math.nan


def eval_auc(records: Iterable[Any]) -> float:
    """Mean over the evaluation points of their mean return (the area under the evaluation
    curve, per point); NaN without evaluations."""
    means = point_means(records)
    return math.fsum(means) / len(means) if means else math.nan
