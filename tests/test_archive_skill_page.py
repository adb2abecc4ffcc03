"""The skill list rendered per skill: byte for byte the whole page's rendering, on both
databases, through the writes that change a listed elite and those that do not."""

import orjson
import pytest
from archive_data import skill, version
from pydantic import TypeAdapter

from codesharp.schemas import archive as s
from codesharp_archive.crud import skills as skill_rows
from codesharp_archive.crud.common import DEFAULT_PAGE_SIZE, keyset_page
from codesharp_archive.crud.skill_page import RenderedSkills, skill_page_json
from codesharp_archive.db import make_engine
from codesharp_archive.models import Skill
from codesharp_archive.store import Store

PAGE = TypeAdapter(s.SkillPage)


@pytest.fixture
def store(db_url):
    store = Store(make_engine(db_url))
    for name, prerequisites, category in (
        ("FindTree", (), "Navigation"),
        ("MineWood", ("FindTree",), "Crafting"),
        ("PlaceTable", ("MineWood", "FindTree"), "Crafting"),
    ):
        store.write(skill_rows.create_skill, skill(name, *prerequisites, category=category))
    yield store
    store.close()


def _whole_page(session, *, cursor=None, limit=DEFAULT_PAGE_SIZE, artifacts=False, **filters) -> bytes:
    """The page read whole as ORM rows, validated and rendered at once."""
    query = skill_rows.listed_skill_query(artifacts, **filters)
    page = keyset_page(session, query, Skill.index, cursor, limit, s.SkillPublic.model_validate)
    return PAGE.dump_json(PAGE.validate_python(page))


def _both(store: Store, rendered: RenderedSkills, **query) -> tuple[bytes, bytes]:
    return store.read(_whole_page, **query), store.read(skill_page_json, rendered, **query)


def _same(store: Store, rendered: RenderedSkills, **query) -> dict:
    whole, joined = _both(store, rendered, **query)
    assert joined == whole
    return orjson.loads(joined)


def test_pages_filters_and_artifacts_render_as_the_whole_page(store):
    rendered = RenderedSkills()
    first = _same(store, rendered, limit=2)
    assert [item["name"] for item in first["items"]] == ["FindTree", "MineWood"] and first["next_cursor"]
    rest = _same(store, rendered, limit=2, cursor=first["next_cursor"])
    assert [item["name"] for item in rest["items"]] == ["PlaceTable"] and rest["next_cursor"] is None
    assert [item["name"] for item in _same(store, rendered, category="Crafting")["items"]] == ["MineWood", "PlaceTable"]
    assert _same(store, rendered, max_iteration=0)["items"][2]["prerequisites"] == ["MineWood", "FindTree"]
    before = len(rendered)
    assert all("artifact" in item for item in _same(store, rendered, artifacts=True)["items"])
    assert len(rendered) == before  # answers with artifacts are not kept


def test_a_write_renders_again_only_the_skills_whose_elite_changed(store):
    rendered = RenderedSkills()
    _same(store, rendered)
    assert len(rendered) == 3
    store.write(skill_rows.add_version, "MineWood", version("class Skill:  # v2\n    pass\n", "FindTree"))
    _same(store, rendered)
    assert len(rendered) == 3  # a new version that is not the elite: every listed answer kept

    store.write(skill_rows.record_success_rates, [s.SuccessRateIn(skill="MineWood", value=0.25)])
    assert _same(store, rendered)["items"][1]["success_rate"] == 0.25
    store.write(skill_rows.quarantine_version, "MineWood", 1, "its reward was NaN")
    assert _same(store, rendered)["items"][1]["quarantine_reason"] == "its reward was NaN"
    store.write(skill_rows.set_elite, "MineWood", 2)
    assert _same(store, rendered)["items"][1]["version"] == 2
    assert len(rendered) == 6  # one new answer per change of MineWood's elite
