"""The skill list's JSON, rendered per skill and kept while each skill's elite is unchanged.

Every committed write moves the archive revision, and the next ``GET /v1/skills`` renders
its page again. Most writes (a new version, a mutation, a run's record) leave the listed
elites as they were, and reading a 100-skill page as ORM rows and validating it costs
~10 ms of the server's cores, while readers of that page wait. A listed skill's answer is
read from its row and its elite version's row, and both are immutable but for the elite's
success rate and quarantine reason: skills are never renamed or deleted, and a version's
code, conditions, certificate and artifact never change. So (skill id, elite version id,
success rate, quarantine reason) names one answer. A page is one query of those columns;
only the skills whose tuple is not kept are read as ORM rows and rendered, and the page is
their JSON joined. Its bytes equal the whole page's rendering (a test compares them).
"""

from typing import Any

import orjson
from pydantic import TypeAdapter
from sqlalchemy import select
from sqlalchemy.orm import Session

from codesharp.lru import LRUCache
from codesharp.schemas import archive as s
from codesharp_archive.crud.common import DEFAULT_PAGE_SIZE, decode_cursor, encode_cursor
from codesharp_archive.crud.skills import listed_skill_query, listed_skills
from codesharp_archive.models import Skill, SkillVersion

ElitePosition = tuple[int, int, float | None, str | None]
_ITEM = TypeAdapter(s.SkillPublic)
#: What names a listed skill's answer (see the module's docstring), after its index.
_LISTED_STATE = (Skill.index, Skill.id, SkillVersion.id, SkillVersion.success_rate, SkillVersion.quarantine_reason)


class RenderedSkills(LRUCache):
    """Listed skills' JSON by elite state, the ``entries`` most recently used."""

    def __init__(self, entries: int = 2048):
        super().__init__(entries)


def skill_page_json(
    session: Session,
    rendered: RenderedSkills,
    *,
    category: str | None = None,
    iteration: int | None = None,
    max_iteration: int | None = None,
    cursor: str | None = None,
    limit: int = DEFAULT_PAGE_SIZE,
    artifacts: bool = False,
) -> bytes:
    """One page of skills ordered by index, each with its elite version (keyset paging), as
    the JSON of :class:`~codesharp.schemas.archive.SkillPage`; the kept answers of skills
    whose elite state is unchanged are reused (answers with their large artifact are
    rendered each time and not kept)."""
    filters: dict[str, Any] = {"category": category, "iteration": iteration, "max_iteration": max_iteration}
    query = listed_skills(select(*_LISTED_STATE), **filters).order_by(Skill.index).limit(limit + 1)
    if (after := decode_cursor(cursor)) is not None:
        query = query.where(Skill.index > after)
    rows = session.execute(query).all()
    next_cursor = encode_cursor(rows[limit - 1].index) if len(rows) > limit else None
    states: list[ElitePosition] = [tuple(row[1:]) for row in rows[:limit]]
    items = {state: item for state in states if not artifacts and (item := rendered.get(state)) is not None}
    missing = {state[0]: state for state in states if state not in items}  # by skill id
    if missing:
        for skill in session.scalars(listed_skill_query(artifacts).where(Skill.id.in_(list(missing)))).unique():
            state = missing[skill.id]  # read in the same snapshot as the page's query
            items[state] = _ITEM.dump_json(s.SkillPublic.model_validate(skill))
            if not artifacts:
                rendered.put(state, items[state])
    return b'{"items":[%s],"next_cursor":%s}' % (b",".join(items[state] for state in states), orjson.dumps(next_cursor))
