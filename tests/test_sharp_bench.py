"""``codesharp bench sharp`` runs end to end at tiny scale and prints its JSON figures; with
``--compile-cache``, so that its programs load from the compilation cache once an earlier
run filled it, like every other test's."""

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow


def test_bench_sharp_prints_the_contract_keys():
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "codesharp.cli",
            "bench",
            "sharp",
            "--skills",
            "6",
            "--envs",
            "4",
            "--steps",
            "4",
            "--repeats",
            "1",
            "--compile-cache",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    figures = json.loads(result.stdout.strip().splitlines()[-1])
    assert {"raw_sps", "wrapped_sps", "ratio", "raw_compile_s", "wrapped_compile_s", "skills", "envs"} <= set(figures)
    assert figures["skills"] == 6 and figures["envs"] == 4 and figures["raw_sps"] > 0 and figures["wrapped_sps"] > 0
    assert figures["compile_cache"] is True and figures["raw_compile_s"] > 0  # a cache load, once the cache holds them
    # Craftax's own step (its reset of a finished episode included) and the archive's own program
    assert figures["craftax_sps"] > 0 and figures["craftax_compile_s"] > 0 and figures["archive_compile_s"] > 0
    assert figures["archive_compile_s_of_first"]["skills"] == 1  # the slope runs from the first of the 6 skills
    assert figures["craftax_compile_ratio"] == pytest.approx(
        figures["wrapped_compile_s"] / figures["craftax_compile_s"], abs=0.01
    )
