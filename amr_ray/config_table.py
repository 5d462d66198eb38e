"""The README's config table, generated from config.py's field descriptions.

config.py is the one place that knows the defaults and documents each field; the README's
table is rendered from it so the two cannot drift (tests/test_config_table.py fails when the
README's table is not the generated one).

    python -m amr_ray.config_table            # rewrite the table in README.md
    python -m amr_ray.config_table --check    # exit 1 if README.md's table is stale
"""

from __future__ import annotations

import argparse
import sys
import types
import typing
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import annotated_types as at
from pydantic import BaseModel
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined

from amr_ray.config import ExperimentConfig

BEGIN = (
    "<!-- config-table: generated from amr_ray/config.py by `python -m amr_ray.config_table` -->"
)
END = "<!-- /config-table -->"
README = Path(__file__).resolve().parents[1] / "README.md"


def _type_name(tp: Any) -> str:
    """A field's type as a reader of YAML sees it: `int`, `"env" | int`, `list[int | str]`."""
    if tp is type(None):
        return "null"
    origin = typing.get_origin(tp)
    if origin is typing.Literal:
        return " | ".join(f'"{a}"' if isinstance(a, str) else repr(a) for a in typing.get_args(tp))
    if origin in (typing.Union, types.UnionType):
        return " | ".join(_type_name(a) for a in typing.get_args(tp))
    if origin in (list, dict):
        return f"{origin.__name__}[{', '.join(_type_name(a) for a in typing.get_args(tp))}]"
    if tp is Any:
        return "any"
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return "mapping"
    return tp.__name__


def _bounds(info: FieldInfo) -> str:
    """The numeric bounds a validator enforces, e.g. ', >= 0, <= 1' (empty: none)."""
    parts = []
    for m in info.metadata:
        if isinstance(m, at.Gt):
            parts.append(f"> {m.gt}")
        elif isinstance(m, at.Ge):
            parts.append(f">= {m.ge}")
        elif isinstance(m, at.Lt):
            parts.append(f"< {m.lt}")
        elif isinstance(m, at.Le):
            parts.append(f"<= {m.le}")
    return f", {', '.join(parts)}" if parts else ""


def _yaml(v: Any) -> str:
    """A default as it would be written in the YAML config."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, list):
        return "[" + ", ".join(_yaml(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_yaml(x)}" for k, x in v.items()) + "}"
    return str(v)


def _default(info: FieldInfo) -> str:
    if info.default_factory is not None:
        return f"`{_yaml(info.default_factory())}`"  # type: ignore[call-arg]
    if info.default is PydanticUndefined:
        return "required"
    return f"`{_yaml(info.default)}`"


def _model_of(tp: Any) -> tuple[type[BaseModel] | None, bool]:
    """(the section model a field holds, whether it is a list of them)."""
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return tp, False
    if typing.get_origin(tp) is list:
        (item,) = typing.get_args(tp)
        if isinstance(item, type) and issubclass(item, BaseModel):
            return item, True
    return None, False


def _optional_model(tp: Any) -> type[BaseModel] | None:
    """The section model of an optional section (`heldout: HeldoutConfig | None`)."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and isinstance(args[0], type) and issubclass(args[0], BaseModel):
            return args[0]
    return None


def rows(model: type[BaseModel] = ExperimentConfig, prefix: str = "") -> Iterator[list[str]]:
    """(key, type, default, description) per field, sections expanded in place: `ga.x`, and
    `faults[].x` for each field of a list's items. A field without a description is an error:
    the table would silently lose it."""
    for name, info in model.model_fields.items():
        key = f"{prefix}{name}"
        if not info.description:
            raise ValueError(f"{model.__name__}.{name}: no Field(description=...)")
        sub, many = _model_of(info.annotation)
        if sub is not None and not many:
            yield from rows(sub, f"{key}.")  # a section: its fields are the keys
            continue
        yield [
            f"`{key}`",
            _type_name(info.annotation) + _bounds(info),
            _default(info),
            info.description,
        ]
        if sub is not None:
            yield from rows(sub, f"{key}[].")
        optional = _optional_model(info.annotation)
        if optional is not None:  # null by default; its keys once given
            yield from rows(optional, f"{key}.")


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def table() -> str:
    lines = ["| key | type | default | description |", "| --- | --- | --- | --- |"]
    lines += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in rows()]
    return "\n".join(lines)


def render(readme: str) -> str:
    """`readme` with the text between the markers replaced by the generated table."""
    head, sep, rest = readme.partition(BEGIN)
    _, sep2, tail = rest.partition(END)
    if not (sep and sep2):
        raise ValueError(f"README: the markers {BEGIN!r} ... {END!r} are missing")
    return f"{head}{BEGIN}\n{table()}\n{END}{tail}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m amr_ray.config_table", description=__doc__)
    ap.add_argument("--readme", type=Path, default=README)
    ap.add_argument("--check", action="store_true", help="exit 1 if the README's table is stale")
    args = ap.parse_args(argv)
    text = args.readme.read_text()
    new = render(text)
    if args.check:
        if new != text:
            print(f"{args.readme}: the config table is stale; run python -m amr_ray.config_table")
            return 1
        return 0
    if new != text:
        args.readme.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
