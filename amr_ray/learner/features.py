"""The AMR network's input features by name, in the order learner/amr.py computes them:
x = [|delta|, r, H(s), H(s')]. A module of its own, without compiled code, so that the config
can name features (amr.freeze) without loading the kernels."""

from __future__ import annotations

FEATURE_NAMES = ("delta", "r", "hs", "hs2")  # |delta|, r, H(s), H(s')
FEATURE_LABELS = ("|delta|", "r", "H(s)", "H(s')")


def feature_index(feature: int | str) -> int:
    """The index of a feature given by name (FEATURE_NAMES) or index (ValueError if none)."""
    if isinstance(feature, bool):
        raise ValueError(f"not a feature: {feature!r}")
    if isinstance(feature, int):
        if 0 <= feature < len(FEATURE_NAMES):
            return feature
    elif feature in FEATURE_NAMES:
        return FEATURE_NAMES.index(feature)
    raise ValueError(
        f"not a feature: {feature!r} (one of {', '.join(FEATURE_NAMES)} or 0-"
        f"{len(FEATURE_NAMES) - 1})"
    )
