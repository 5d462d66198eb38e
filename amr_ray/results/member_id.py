"""A member's identity (issue 17): one typed value, `MemberId` (population, generation, arm,
index), with one string form, formatted and parsed here only.

The string form is in stored data (trial ids, file names, parent ids, checkpoint keys) and
so never changes: `g003-amr-07` (generation, at least 3 digits; arm; index, at least 2
digits) and, in a study, `<population>.g003-amr-07` (population names have no '.': see
config.POPULATION_NAME). A plain run's keys carry no population: its one population is the
run, named by the run's name.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Final

from amr_ray.results.schema import ARMS

_OWN_RE: Final = re.compile(rf"^g(\d{{3,}})-({'|'.join(ARMS)})-(\d{{2,}})$")
_POPULATION_RE: Final = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]*$")
# The generation of a key (group 1), as a DuckDB (RE2) pattern: integrity.py checks that a
# trial's file sits in its generation's partition with it, in SQL.
GENERATION_SQL_RE: Final = rf"(?:^|\.)g(\d{{3,}})-(?:{'|'.join(ARMS)})-\d{{2,}}$"


@dataclass(frozen=True, order=True)
class MemberId:
    """Who a trial is: its population (None: a plain run's, whose keys carry none), its
    generation, its arm and its index within the arm. `key` is the one string form."""

    population: str | None
    generation: int
    arm: str
    index: int

    def __post_init__(self) -> None:
        if self.arm not in ARMS:
            raise ValueError(f"not an arm: {self.arm!r}")
        if self.generation < 0 or self.index < 0:
            raise ValueError(f"negative generation or index: {self!r}")
        if self.population is not None and not _POPULATION_RE.match(self.population):
            raise ValueError(f"not a population name: {self.population!r}")

    @property
    def own_key(self) -> str:
        """The key within its population: `g003-amr-07`."""
        return f"g{self.generation:03d}-{self.arm}-{self.index:02d}"

    @property
    def key(self) -> str:
        """`g003-amr-07`; in a study `reacher-s1.g003-amr-07`."""
        own = self.own_key
        return own if self.population is None else f"{self.population}.{own}"

    def __str__(self) -> str:
        return self.key

    def in_population(self, population: str | None) -> MemberId:
        """The same member as `population`'s (a study names its members' keys so)."""
        return MemberId(population, self.generation, self.arm, self.index)

    @classmethod
    def parse(cls, key: str) -> MemberId:
        """The member of `key` (ValueError, naming it, for anything else)."""
        population, own = split_population(key)
        m = _OWN_RE.match(own)
        if m is None:
            raise ValueError(f"not a member key: {key!r}")
        return cls(population, int(m.group(1)), m.group(2), int(m.group(3)))


def member_key(generation: int, arm: str, index: int, population: str | None = None) -> str:
    """`MemberId(...).key`: the string form of a member."""
    return MemberId(population, generation, arm, index).key


def parse_member_key(key: str) -> tuple[int, str, int]:
    """(generation, arm, index) of `g003-amr-07`, also of a study's `reacher-s1.g003-amr-07`."""
    m = MemberId.parse(key)
    return m.generation, m.arm, m.index


def split_population(key: str) -> tuple[str | None, str]:
    """`reacher-s1.g003-amr-07` -> ('reacher-s1', 'g003-amr-07'); no prefix -> (None, key).
    Only the prefix is checked (the rest may be any file key: integrity names strays)."""
    population, sep, rest = key.rpartition(".")
    if not sep:
        return None, key
    if not _POPULATION_RE.match(population):
        raise ValueError(f"not a member key: {key!r}")
    return population, rest


def population_of(key: str) -> str | None:
    """The population prefix of `key`; None without one or for a key that has none valid."""
    try:
        return split_population(str(key))[0]
    except ValueError:
        return None
