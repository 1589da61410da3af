"""Every number E8's and the gate's write-ups quote is found in, or computed from, their JSON."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.scripts import load_script

ROOT = Path(__file__).resolve().parents[1]
E8_README = "experiments/e8/README.md"


@pytest.fixture(scope="module")
def check():
    return load_script("experiments/check_numbers.py", "check_numbers")


def _writeup(check, name: str):
    return next(w for w in check.WRITEUPS if w.name == name)


@pytest.mark.parametrize("name", ["e8", "gate"])
def test_every_quoted_number_is_backed_by_the_committed_json(check, name):
    writeup = _writeup(check, name)
    unbacked = check.check(writeup)
    assert not unbacked, [f"{q.path}:{q.line}: {q.text}" for q in unbacked]
    # the texts are read at all: a selector that matched nothing would pass vacuously
    assert len(check.writeup_quotes(writeup, check.candidates(writeup))) > 50


def test_a_planted_wrong_number_is_reported(check):
    writeup = _writeup(check, "e8")
    text = (ROOT / E8_README).read_text()
    served = "| **79.2 ± 85.1** |"  # the served default's mean ± std on LunarLander
    assert text.count(served) == 1
    planted = text.replace(served, "| **81.7 ± 85.1** |")
    unbacked = check.check(writeup, texts={E8_README: planted})
    assert [(q.path, q.text) for q in unbacked] == [(E8_README, "81.7")]
    line = next(i for i, t in enumerate(planted.splitlines(), 1) if "81.7 ± 85.1" in t)
    assert unbacked[0].line == line


def test_a_wrong_interval_in_the_gate_table_is_reported(check):
    writeup = _writeup(check, "gate")
    path = "experiments/e8/gate/gate.md"
    text = (ROOT / path).read_text()
    row = next(t for t in text.splitlines() if t.startswith("| gated default |"))
    low = row.split("[")[1].split(",")[0]
    wrong = f"{float(low) - 4.4:.1f}"
    unbacked = check.check(writeup, texts={path: text.replace(f"[{low},", f"[{wrong},")})
    assert [q.text for q in unbacked] == [wrong]


def test_what_is_not_data_is_skipped(check):
    text = (
        "# E8: T = 500k, 2x, 8.3e-4, seeds 10–14, `5f9bd1a`\n\n"
        "~2,900 or ~100–150; 4 of 5; 500,000..500,099\n\n"
        "```bash\nrun --seed 123456 --episodes 777.7\n```\n"
    )
    printed = [q.text for q in check.quotes("x.md", text, None)]
    assert printed == ["500,000", "500,099"]  # allow-listed in E8's entry, not skipped here
    assert all(check.backed(q, {}, check.E8_ALLOW) for q in check.quotes("x.md", text, None))


def test_a_paragraph_is_checked_against_the_task_it_names(check):
    values = {"Hopper-v5": [374.1], "LunarLander-v3": [79.2], None: []}
    (hopper,) = check.quotes("x.md", "On Hopper it served 374.1.", None, values)
    (lunar,) = check.quotes("x.md", "On LunarLander it served 374.1.", None, values)
    assert check.backed(hopper, values, {}) and not check.backed(lunar, values, {})
    (anywhere,) = check.quotes("x.md", "It served 374.1.", None, values)
    assert check.backed(anywhere, values, {})  # a paragraph naming no task may cite any


def test_rounding_to_the_printed_digits(check):
    values = {None: sorted([0.7777777777777778, 1176.6338495529462, 290.4795262201842])}
    for printed, ok in [
        ("0.78", True),
        ("0.77", False),
        ("1,176.6", True),
        ("1,176.7", False),
        ("290", True),
        ("291", False),
        ("−0.78", True),
    ]:
        (q,) = check.quotes("x.md", f"the value is {printed} here", None)
        assert check.backed(q, values, {}) is ok, printed


def test_the_command_line(check, capsys):
    assert check.main(["--only", "gate"]) == 0
    assert "gate: " in capsys.readouterr().out
    with pytest.raises(SystemExit):
        check.main(["--help"])
