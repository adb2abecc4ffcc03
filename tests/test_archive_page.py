"""The archive's page in a real browser: Debian's Chromium, headless, driven by Playwright,
against a live archive service over loopback that the test fills through the REST API.
Screenshots of every view go to ``$CODESHARP_ARTIFACTS/archive-page`` (default
``artifacts/archive-page`` in the checkout)."""

import json
import os
import shutil
import time
from pathlib import Path

import httpx
import pytest
from archive_data import add_seed, skill, version
from conftest import TOKEN, live_archive

from codesharp.schemas import archive as s

pytestmark = pytest.mark.slow

HOSTILE = '<script>window.pwned = 1</script>"><img src=x onerror="window.pwned = 2">'
ARTIFACTS = Path(os.environ.get("CODESHARP_ARTIFACTS", Path(__file__).parent.parent / "artifacts")) / "archive-page"


def _chromium() -> str:
    found = shutil.which("chromium") or shutil.which("chromium-browser")
    if found is None:
        pytest.fail(
            "the browser tests need Chromium: apt-get install chromium (Debian), or put it on PATH", pytrace=False
        )
    return found


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        launched = playwright.chromium.launch(
            executable_path=_chromium(),
            headless=True,
            args=["--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"],
        )
        yield launched
        launched.close()


class Page:
    """A browser tab on the archive at ``url`` that records every request it makes."""

    def __init__(self, browser, url: str):
        self.url, self.requests, self.errors = url, [], []
        self.tab = browser.new_page(viewport={"width": 1400, "height": 900})
        self.tab.on("request", lambda request: self.requests.append(request.url))
        self.tab.on("pageerror", lambda error: self.errors.append(str(error)))
        self.tab.on("console", lambda message: self.errors.append(message.text) if message.type == "error" else None)
        self.tab.on(
            "response",
            lambda response: (
                self.errors.append(f"{response.status} {response.url}") if response.status >= 400 else None
            ),
        )

    def open(self, hash_: str = "") -> None:
        self.tab.goto(f"{self.url}/{hash_}")

    def rendered(self, view: str, timeout_s: float = 20, **expected) -> dict:
        """What the page says it rendered last, once it is ``view`` with ``expected`` (polled
        from here: the page's policy forbids the string evaluation Playwright's waits use)."""
        deadline = time.monotonic() + timeout_s
        while True:
            rendered = self.tab.evaluate("() => window.codesharpRendered || null")
            if rendered and rendered.get("view") == view and expected.items() <= rendered.items():
                return rendered
            if time.monotonic() > deadline:
                raise AssertionError(f"the page did not render {view} within {timeout_s} s (last: {rendered})")
            time.sleep(0.1)

    def shot(self, name: str) -> None:
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        self.tab.screenshot(path=str(ARTIFACTS / f"{name}.png"), full_page=True)


def _fill(client) -> None:
    add_seed(client)
    client.create_skill(
        skill(
            "MineWood",
            "FindTree",
            category="Gathering",
            code="class Skill:\n    def _finalize(self, prev, cur):\n        # wood\n        return 3, 1.0, True\n",
        )
    )
    client.create_skill(
        skill("PlaceTable", "MineWood", "FindTree", code=f"# {HOSTILE}\nclass Skill:\n    pass\n").model_copy(
            update={"description": HOSTILE}
        )
    )
    client.add_version(
        "MineWood",
        version(
            "class Skill:  # shorter\n    pass\n",
            "FindTree",
            origin=s.SkillOrigin.mutation,
            mutation_heuristic="Simplicity",
        ),
    )
    for step, value in ((1000, 0.1), (2000, 0.35), (3000, 0.6)):
        client.record_success_rates([s.SuccessRateIn(skill="MineWood", value=value, episodes=10, env_step=step)])
    client.create_proposal(
        s.ProposalCreate(
            client_key="it1/p0",
            iteration=1,
            name=HOSTILE[:80],
            category="Crafting",
            status=s.ProposalStatus.implement_failed,
            error=HOSTILE,
        )
    )
    client.upsert_iteration(s.IterationUpsert(number=1, phase=s.IterationPhase.discovery))
    client.create_fm_call(
        s.FMCallCreate(
            role="judge",
            model="fake-model",
            prompt_hash="h" * 16,
            request={"q": HOSTILE},
            response=HOSTILE,
            latency_s=0.42,
            iteration=1,
            tokens_in=12,
            tokens_out=34,
        )
    )


def test_the_page_shows_the_archive_live_as_text_and_stays_on_its_origin(browser, sqlite_template, tmp_path):
    from codesharp.clients.archive import ArchiveClient

    db = tmp_path / "archive.db"
    shutil.copy(sqlite_template, db)
    with live_archive(f"sqlite:///{db}") as server, ArchiveClient(server.url, TOKEN) as client:
        _fill(client)
        headers = httpx.get(f"{server.url}/ui/", timeout=10).headers
        assert (
            "script-src 'self'" in headers["content-security-policy"] and headers["x-content-type-options"] == "nosniff"
        )
        assert httpx.get(f"{server.url}/", timeout=10, follow_redirects=False).headers["location"] == "/ui/"
        page = Page(browser, server.url)
        page.open("ui/")
        assert page.rendered("skills")["skills"] == 5
        shown = page.tab.locator(".dag .node").evaluate_all("ns => ns.map(n => n.dataset.name)")
        assert sorted(shown) == sorted(["FindTree", "FindLake", "FindCow", "MineWood", "PlaceTable"])
        edges = page.tab.locator(".dag line").evaluate_all("ls => ls.map(l => [l.dataset.source, l.dataset.target])")
        assert ["MineWood", "PlaceTable"] in edges and ["FindTree", "MineWood"] in edges
        page.shot("skills")

        # A skill added through the API appears without a reload.
        client.create_skill(skill("CraftPickaxe", "PlaceTable", category="Crafting"))
        page.tab.wait_for_selector('.dag .node[data-name="CraftPickaxe"]', timeout=15_000)

        # Clicking a node opens its page: code, pseudo-code, versions, the success-rate chart.
        page.tab.locator('.dag .node[data-name="MineWood"]').hover()  # its edges light up
        assert sorted(page.tab.locator(".dag line.hot").evaluate_all("ls => ls.map(l => l.dataset.source)")) == [
            "FindTree",
            "MineWood",
        ]
        page.tab.locator('.dag .node[data-name="MineWood"]').click()
        page.rendered("skill", name="MineWood")
        assert "return 3, 1.0, True" in page.tab.locator("pre.code").inner_text()
        assert page.tab.locator("pre.code .tok-kw").count() > 0  # highlighted
        assert page.tab.locator("table tr").count() == 3  # two versions
        assert page.tab.locator("text=Simplicity").count() == 1
        assert page.tab.locator("svg.chart polyline").count() == 1
        page.shot("skill")

        # Hostile text is shown as text, never run or parsed as HTML.
        page.open("ui/#/skill/PlaceTable")
        page.rendered("skill", name="PlaceTable")
        assert (
            HOSTILE in page.tab.locator("dl.facts").inner_text()
            and HOSTILE in page.tab.locator("pre.code").inner_text()
        )
        page.open("ui/#/proposals")
        assert page.rendered("proposals")["rows"] == 1
        assert HOSTILE in page.tab.locator("table").inner_text()
        page.shot("proposals")
        for view in ("iterations", "fm-calls", "benchmarks"):
            page.open(f"ui/#/{view}")
            page.tab.wait_for_selector("main table, main p.muted", timeout=15_000)
            page.shot(view)
        page.open("ui/#/fm-calls")
        page.tab.locator("main table a").first.click()
        page.tab.wait_for_selector("text=Response", timeout=15_000)
        assert HOSTILE in page.tab.locator("main").inner_text()
        page.shot("fm-call")
        assert page.tab.evaluate("() => window.pwned === undefined")
        assert page.tab.locator("main img, main script").count() == 0
        assert not page.errors, page.errors
        off_origin = [u for u in page.requests if not u.startswith(server.url)]
        assert page.requests and not off_origin, off_origin


def test_the_dag_of_500_skills_loads_and_renders(browser, sqlite_template, tmp_path):
    from codesharp.clients.archive import ArchiveClient
    from codesharp.sharp.synthetic import synthetic_archive

    db = tmp_path / "archive.db"
    shutil.copy(sqlite_template, db)
    with live_archive(f"sqlite:///{db}") as server, ArchiveClient(server.url, TOKEN) as client:
        for index, spec, code in synthetic_archive(500):  # the library, then realistic variants
            client.create_skill(
                s.SkillCreate(
                    name=spec.name,
                    category=spec.category,
                    description=spec.description,
                    index=index,
                    version=s.VersionCreate(
                        code=code,
                        success_condition=spec.success_condition,
                        conditions=[
                            s.ConditionCreate(condition=c.condition, prerequisite=c.prerequisite)
                            for c in spec.conditions
                        ],
                    ),
                )
            )
        page = Page(browser, server.url)
        started = time.perf_counter()
        page.open("ui/")
        rendered = page.rendered("skills", timeout_s=60)
        wall = time.perf_counter() - started
        assert rendered["skills"] == 500 and page.tab.locator(".dag .node").count() == 500
        page.shot("skills-500")
        figures = {"skills": 500, "render_ms": round(rendered["ms"], 1), "load_and_render_s": round(wall, 3)}
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        (ARTIFACTS / "skills-500.json").write_text(json.dumps(figures))
        print(json.dumps(figures))
