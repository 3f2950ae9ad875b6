"""The fault survey (``tests/faults/survey.py``, issue 58) in the slow suite: every case gives what it should,
with no traceback, hang, silent result or damaged folder. About 200 commands; a few minutes on 2 cores."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent / "faults"))


@pytest.mark.slow
def test_every_case_of_the_fault_survey_passes(tmp_path):
    import survey

    outcomes = survey.survey(keep=tmp_path / "ws")
    assert len(outcomes) >= 150
    failed = [f"{o.case.name}: {o.verdict}: {o.detail}" for o in outcomes if o.verdict != "pass"]
    assert not failed, "\n".join(failed)
