"""benchmarks/README.md is generated from benchmarks/results/*.json and must match them."""

from __future__ import annotations

from pathlib import Path

from tests.scripts import load_script

ROOT = Path(__file__).resolve().parents[1]


def _module():
    return load_script("benchmarks/make_readme.py", "make_readme")


def test_benchmarks_readme_is_generated_from_results():
    module = _module()
    assert (ROOT / "benchmarks/README.md").read_text() == module.render(), (
        "benchmarks/README.md is stale: run .venv/bin/python benchmarks/make_readme.py"
    )


def test_tables_carry_the_numbers_of_the_results():
    import json

    module = _module()
    serve = json.loads((ROOT / "benchmarks/results/serve.json").read_text())
    text = module.serve_section()
    act5 = serve["scenarios"]["act5_c1"]
    assert (
        f"| /act 5 members, 1 conn | {act5['throughput_rps']:.0f} | {act5['p50_ms']:.3f} |" in text
    )
    ratio = serve["summary"]["act_vs_healthz_p50_ratio"]
    assert f"{ratio:.2f} | ≤ 1.6 {'✓' if ratio <= 1.6 else '✗'}" in text


def test_cnn_serving_table_carries_the_numbers_of_its_results():
    import json

    module = _module()
    data = json.loads((ROOT / "benchmarks/results/serve_cnn.json").read_text())
    text = module.cnn_section()
    for row in data["scenarios"].values():
        answering = row.get("answering", row["members"])  # a request naming fewer members
        members = (
            row["members"] if answering == row["members"] else f"{answering} of {row['members']}"
        )
        assert (
            f"| {members} | {row['connections']} | {row['batching']} | "
            f"{row['throughput_rps']:.0f} | {row['p50_ms']:.2f} |"
        ) in text
    assert (
        f"| p50, 5 vs 1 member, 1 connection | {data['summary']['p50_5_vs_1_member_c1']:.2f} |"
        in text
    )
    one = data["summary"]["p50_one_of_5_vs_1_member_bundle_c1"]
    assert f"| p50, 1 of 5 members vs a 1-member bundle, 1 connection | {one:.2f} |" in text
