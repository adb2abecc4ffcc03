"""Property-based fuzzing of the archive's OpenAPI spec over real HTTP: no input, however
odd, may produce a server error. Runs against SQLite and PostgreSQL.

The operations are driven through Hypothesis directly (schemathesis generates the
cases); its pytest plugin is not used.
"""

import os

import pytest
import schemathesis
from archive_data import add_seed, skill
from conftest import AUTH, TOKEN, live_archive
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import not_a_server_error

from codesharp.clients.archive import ArchiveClient

EXAMPLES_PER_OPERATION = int(os.environ.get("CODESHARP_FUZZ_EXAMPLES", "25"))


def _fuzz_operation(operation) -> None:
    @given(case=operation.as_strategy())
    @settings(
        max_examples=EXAMPLES_PER_OPERATION,
        deadline=None,
        suppress_health_check=list(HealthCheck),
        derandomize=True,
        database=None,
    )
    def run(case):
        case.call_and_validate(headers=AUTH, checks=[not_a_server_error])

    run()


@pytest.mark.slow
def test_no_input_causes_a_server_error(db_url):
    with live_archive(db_url) as server:
        with ArchiveClient(server.url, TOKEN) as client:
            add_seed(client)
            client.create_skill(skill("MineWood", "FindTree"))
        schema = schemathesis.openapi.from_url(f"{server.url}/openapi.json")
        operations = [result.ok() for result in schema.get_all_operations()]
        assert len(operations) >= 30
        failures = []
        for operation in operations:
            try:
                _fuzz_operation(operation)
            except Exception as error:  # noqa: BLE001 - collect every failing operation
                failures.append(f"{operation.label}: {str(error)[:2000]}")
        assert not failures, "\n\n".join(failures)
