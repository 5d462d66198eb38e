"""A member's identity (results/member_id.py): one typed value with one string form, which
is in stored data and so must never change."""

from __future__ import annotations

import pytest

from amr_ray.evolution.genetics import member_key, study_key
from amr_ray.results.member_id import (
    GENERATION_SQL_RE,
    MemberId,
    parse_member_key,
    population_of,
    split_population,
)
from amr_ray.results.schema import ARMS


@pytest.mark.parametrize("arm", ARMS)
@pytest.mark.parametrize("population", [None, "reacher-s1", "P_2"])
def test_parse_of_the_string_form_is_the_member(arm, population):
    for generation, index in ((0, 0), (3, 7), (12, 105), (1000, 99)):
        m = MemberId(population, generation, arm, index)
        assert MemberId.parse(m.key) == m and str(m) == m.key
        assert MemberId.parse(m.own_key) == m.in_population(None)
        assert parse_member_key(m.key) == (generation, arm, index)
        assert population_of(m.key) == population


def test_the_string_form_is_the_stored_one():
    assert MemberId(None, 3, "amr", 7).key == "g003-amr-07" == member_key(3, "amr", 7)
    assert MemberId("reacher-s1", 3, "amr", 7).key == "reacher-s1.g003-amr-07"
    assert study_key("reacher-s1", "g003-amr-07") == "reacher-s1.g003-amr-07"
    assert MemberId(None, 0, "freeze_hs2", 3).key == "g000-freeze_hs2-03"
    assert MemberId(None, 1234, "baseline", 100).key == "g1234-baseline-100"
    assert sorted([MemberId(None, 1, "amr", 2), MemberId(None, 0, "amr", 9)])[0].generation == 0


@pytest.mark.parametrize(
    "bad",
    [
        "", "g003-amr-07.parquet", "g3-amr-07", "g003-amr-7", "g003-AMR-07", "g003-bogus-07",
        "x.y.g003-amr-07", ".g003-amr-07", "a b.g003-amr-07", "g003-amr-07-1", "reacher",
        "-s1.g003-amr-07", "g-003-amr-07",
    ],
)  # fmt: skip
def test_garbage_is_refused(bad):
    with pytest.raises(ValueError):
        MemberId.parse(bad)


def test_a_member_id_is_only_ever_valid():
    for args in (
        (None, 0, "bogus", 0),
        (None, -1, "amr", 0),
        (None, 0, "amr", -1),
        ("a.b", 0, "amr", 0),
    ):
        with pytest.raises(ValueError):
            MemberId(*args)


def test_the_prefix_alone_is_split_for_any_file_key():
    # integrity.py names stray files: only the population prefix is read from them
    assert split_population("reacher-s1.whatever") == ("reacher-s1", "whatever")
    assert split_population("g003-amr-07") == (None, "g003-amr-07")
    assert population_of("a b.g003-amr-07") is None


def test_the_sql_pattern_finds_the_generation_of_every_arm():
    import duckdb

    keys = [MemberId(p, 12, arm, 3).key for arm in ARMS for p in (None, "pop-1")]
    con = duckdb.connect()
    try:
        got = con.execute(
            "SELECT regexp_extract(k, $re, 1) FROM unnest($keys) AS t(k)",
            {"re": GENERATION_SQL_RE, "keys": keys},
        ).fetchall()
    finally:
        con.close()
    assert [g for (g,) in got] == ["012"] * len(keys)
