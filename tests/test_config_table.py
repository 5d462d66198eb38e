"""The README's config table is the one generated from config.py's field descriptions."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import BaseModel, Field

from amr_ray import config_table
from amr_ray.config import ExperimentConfig

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_config_table_is_generated_from_config() -> None:
    text = README.read_text()
    assert config_table.render(text) == text, (
        "README.md's config table differs from config.py's descriptions: run "
        "`python -m amr_ray.config_table`"
    )


def test_check_mode_flags_a_stale_table(tmp_path: Path) -> None:
    stale = tmp_path / "README.md"
    stale.write_text(f"# x\n{config_table.BEGIN}\n| old |\n{config_table.END}\ntail\n")
    assert config_table.main(["--readme", str(stale), "--check"]) == 1
    assert config_table.main(["--readme", str(stale)]) == 0
    assert config_table.main(["--readme", str(stale), "--check"]) == 0
    text = stale.read_text()
    assert text.startswith("# x\n") and text.endswith(f"{config_table.END}\ntail\n")


def test_every_config_key_has_a_row_with_its_default() -> None:
    rows = {r[0].strip("`"): r for r in config_table.rows()}
    cfg = ExperimentConfig()
    assert rows["ga.generations"][2] == f"`{cfg.ga.generations}`"
    assert rows["agent.time_limit"][1] == '"env" | int'
    assert rows["ray.num_cpus"][2] == "`null`"
    assert rows["populations[].name"][2] == "required"
    for section in ("ga", "agent", "amr", "ray", "controls"):
        for name in type(getattr(cfg, section)).model_fields:
            assert f"{section}.{name}" in rows


def test_a_field_without_a_description_is_an_error() -> None:
    class Bare(BaseModel):
        documented: int = Field(1, description="has one")
        bare: int = 2

    with pytest.raises(ValueError, match=r"Bare\.bare: no Field\(description"):
        list(config_table.rows(Bare))
