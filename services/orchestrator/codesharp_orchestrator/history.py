"""The archive as it was at each iteration of its run, read from an archive export.

A skill belongs to the archive from the iteration its proposal was accepted in (the seeds
from iteration 0); its elite is its first version until an accepted mutation promoted
another, at that mutation's iteration. Quarantined versions are left out (a quarantined
elite falls back to the version before it). This is what ``codesharp ablate`` replays in
discovery order and what the refinement analysis compares.
"""

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from codesharp.sharp.certified import CertifiedSkill
from codesharp_archive.graph import complexities


@dataclass(frozen=True)
class ArchiveHistory:
    """Skills, their versions and their promotions, from an export (``codesharp archive
    export``, :meth:`~codesharp.clients.archive.ArchiveClient.export`)."""

    skills: tuple[dict, ...]
    promotions: dict[str, list[tuple[int, int]]]
    """Skill name -> (iteration, version) of each accepted mutation, in order."""
    iterations: int
    """The run's last iteration (at least 1)."""
    learnt: dict[str, tuple[int, int]] = field(default_factory=dict)
    """Skill name -> (successes, trials) of the learnability test, after training, of the
    proposal it was accepted from."""
    compared: dict[tuple[str, int], float] = field(default_factory=dict)
    """(skill name, version) -> the zero-shot rate that made that mutation the elite."""

    @classmethod
    def of(cls, document: dict[str, Any]) -> "ArchiveHistory":
        promotions: dict[str, list[tuple[int, int]]] = {}
        for mutation in sorted(document.get("mutations", []), key=lambda m: (m["iteration"], m["id"])):
            if mutation.get("accepted") and mutation.get("version") is not None:
                promotions.setdefault(mutation["skill"], []).append((mutation["iteration"], mutation["version"]))
        skills = tuple(sorted(document.get("skills", []), key=lambda s: s["index"]))
        last = max([i["number"] for i in document.get("iterations", [])] + [s["iteration"] for s in skills] + [1])
        learnt = {
            p["skill"]: (p["learnability"]["after"]["successes"], p["learnability"]["after"]["trials"])
            for p in document.get("proposals", [])
            if p.get("skill") and p.get("learnability")
        }
        compared = {
            (m["skill"], m["version"]): m["rate_after"]
            for m in document.get("mutations", [])
            if m.get("accepted") and m.get("version") is not None and m.get("rate_after") is not None
        }
        return cls(skills, promotions, last, learnt, compared)

    @staticmethod
    def _usable(skill: dict, runnable: bool) -> dict[int, dict]:
        """Versions not quarantined (``runnable``: with an artifact too)."""
        return {
            v["number"]: v
            for v in skill["versions"]
            if not v.get("quarantine_reason") and (v.get("artifact") or not runnable)
        }

    def first_version(self, skill: dict, runnable: bool = True) -> int | None:
        """The lowest version number of ``skill`` (an exported skill with its versions) that
        is not quarantined and, when ``runnable``, carries its artifact; None when there
        is none."""
        usable = self._usable(skill, runnable)
        return min(usable) if usable else None

    def elite_at(self, skill: dict, iteration: int, runnable: bool = True) -> int | None:
        """The version number the skill's elite had after ``iteration`` (None: not yet in
        the archive; ``runnable``: among the versions with an artifact)."""
        if skill["iteration"] > iteration:
            return None
        usable = self._usable(skill, runnable)
        chosen = [v for t, v in self.promotions.get(skill["name"], []) if t <= iteration and v in usable]
        return chosen[-1] if chosen else self.first_version(skill, runnable)

    def archive_at(self, iteration: int) -> tuple[tuple[CertifiedSkill, ...], np.ndarray]:
        """(skills, goal embeddings) of the archive after ``iteration``, by index."""
        chosen, goals = [], []
        for skill in self.skills:
            number = self.elite_at(skill, iteration)
            if number is None:
                continue
            chosen.append(certified(skill, number))
            goals.append(embedding(skill))
        return tuple(chosen), np.asarray(goals, np.float32).reshape(len(chosen), -1)

    def measured(self, zero_shot_trials: int) -> dict[tuple[int, str], tuple[int, int]]:
        """(index, certificate) of each version -> (successes, trials) the run measured when
        it joined, as the loop seeds a new version's success rate: its first version, the
        learnability test after training of the proposal it was accepted from; an accepted
        mutation's version, the zero-shot rate (over ``zero_shot_trials``
        attempts, ``learner.zero_shot_episodes``). Versions the run never measured (the
        seeds, mutations of older runs) are left out: they start at the prior."""
        found = {}
        for skill in self.skills:
            for version in skill["versions"]:
                counts = self.learnt.get(skill["name"]) if version["number"] == 1 else None
                rate = self.compared.get((skill["name"], version["number"]))
                if rate is not None:
                    counts = (round(rate * zero_shot_trials), zero_shot_trials)
                if counts is not None and counts[1] > 0:
                    found[(skill["index"], version["certificate"])] = counts
        return found

    def complexity_at(self, iteration: int) -> dict[str, int]:
        """C(σ) = 1 + Σ C(prerequisites) (paper §3.3) of each skill in the archive after
        ``iteration``, over the elites as of then."""

        graph = {}
        for skill in self.skills:
            number = self.elite_at(skill, iteration, runnable=False)
            if number is not None:
                version = next(v for v in skill["versions"] if v["number"] == number)
                graph[skill["name"]] = [c["prerequisite"] for c in version["conditions"]]
        present = {name: [p for p in prerequisites if p in graph] for name, prerequisites in graph.items()}
        return complexities(present)

    def refined(self) -> list[tuple[dict, int, int]]:
        """(skill, first version, elite now) of every skill whose elite changed."""
        found = []
        for skill in self.skills:
            first, elite = self.first_version(skill), self.elite_at(skill, self.iterations)
            if first is not None and elite is not None and elite != first:
                found.append((skill, first, elite))
        return found


def certified(skill: dict, number: int) -> CertifiedSkill:
    """Version ``number`` of ``skill`` (an exported skill with its versions) as a
    CertifiedSkill."""
    version = next(v for v in skill["versions"] if v["number"] == number)
    return CertifiedSkill(
        skill["index"], skill["name"], version["code"], version["certificate"], version["artifact"], number
    )


def embedding(skill: dict) -> Sequence[float]:
    if not skill.get("embedding"):
        raise ValueError(f"skill {skill['name']} has no embedding in the archive; a run stores one with every skill")
    return skill["embedding"]["vector"]
