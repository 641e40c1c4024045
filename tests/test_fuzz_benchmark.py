"""The fuzz benchmark (benchmarks/fuzz.py) keeps working: a few hundred cases per target, none failing.

The full run (10^5 cases per target) is a benchmark, recorded in BENCHMARKS.md; this runs the same
code on the same seed's first cases, so a parser change that breaks a promise on them fails here,
and checks that the cases reach past the first check (not everything rejected at the surface)
and that the harness itself notices a crash and a hang.
"""

from __future__ import annotations

import random
import time

import pytest

from benchmarks import fuzz

CASES = 200

# Per target: outcome labels (substrings) that must each occur in the first cases.
REACHED = {
    "cdr": ["rejected: ValueError", "decoded, read"],
    "ch110": ["samples delivered", "bad samples dropped", "total samples recorded"],
    "mcap": ["rejected:", "read to the end, frames", "damaged chunks named"],
    "answer": ["answered", "fell back", "endpoint error", "unusable answer"],
}


@pytest.mark.parametrize("target", fuzz.TARGETS)
def test_the_first_cases_of_each_target_break_no_promise(target, tmp_path):
    result = fuzz.fuzz(target, cases=CASES, seed=0, timeout_s=20.0, progress=False, failures_dir=tmp_path)
    assert result.cases == CASES
    assert (result.crashes, result.hangs, result.contract) == (0, 0, 0), "\n".join(f.line() for f in result.failures)
    for label in REACHED[target]:
        assert any(label in outcome and count > 0 for outcome, count in result.outcomes.items()), (label, result.outcomes)
    assert result.rss_mb[0][0] == 0 and result.rss_mb[-1][0] == CASES and result.rss_end_mb > 0


class _Broken(fuzz.Target):
    name = "broken"

    def case(self, rng: random.Random, index: int, ops: list[str]) -> None:
        ops.append("probe")
        self.last_input = b"input %d" % index
        if index == 3:
            raise KeyError("not a promised error")
        if index == 5:
            time.sleep(5)  # the watchdog ends this one after timeout_s
        if index == 7:
            raise fuzz.Broken("contract", "a promise without an exception")
        self.outcome("fine")


def test_the_harness_counts_a_crash_a_hang_and_a_broken_promise_with_the_case_that_reproduces_them(tmp_path):
    target = _Broken(0.3, tmp_path)
    started = time.monotonic()
    result = fuzz.run_target(target, seed=11, cases=10, progress=False, failures_dir=tmp_path, echo=lambda line: None)
    assert time.monotonic() - started < 4
    assert (result.cases, result.crashes, result.hangs, result.contract) == (10, 1, 1, 1)
    crash, hang, broken = result.failures
    assert (crash.kind, crash.case, crash.seed) == ("crash", 3, 11) and "KeyError" in crash.error
    assert (hang.kind, hang.case) == ("hang", 5) and (broken.kind, broken.case) == ("contract", 7)
    assert open(crash.input_file, "rb").read() == b"input 3"
    assert result.outcomes == {"fine": 7}
