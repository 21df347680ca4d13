"""The validation suite itself: it runs, every reference check passes at modest statistics, outputs are well formed."""

from __future__ import annotations

import json

import pytest

from ppnn.sim.validation import checks_to_json, format_table, run_validation, to_markdown


@pytest.fixture(scope="module")
def checks():
    return run_validation(20_000, seed=77)


def test_all_reference_checks_pass(checks) -> None:
    failed = [f"{c.group}: {c.quantity} = {c.simulated:.4g} vs {c.reference}" for c in checks if not c.passed]
    assert not failed, failed
    names = " ".join(c.quantity for c in checks)
    for key in ("R_CSDA(100 MeV)", "R_CSDA(230 MeV)", "mean exit energy", "exit-angle sigma", "lateral sigma",
                "correlation", "non-elastic", "beyond 3 core sigma", "reaching the exit"):  # fmt: skip
        assert key in names


def test_outputs(checks, tmp_path) -> None:
    table = format_table(checks)
    assert table.count("PASS") == len(checks)
    md = to_markdown(checks, n_protons=20_000, seed=77, seconds=1.0)
    assert md.count("| PASS |") == len(checks) and "NIST PSTAR" in md
    doc = json.loads(checks_to_json(checks, n_protons=20_000))
    assert doc["all_passed"] is True and len(doc["checks"]) == len(checks)


def test_cli_rejects_too_few_protons(capsys) -> None:
    from ppnn.cli.main import main

    assert main(["validate-physics", "--protons", "10"]) == 2
    assert "--protons must be >= 1000" in capsys.readouterr().err
