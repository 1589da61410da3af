"""Check that every number a write-up quotes is found in, or computed from, the JSON it cites.

    .venv/bin/python experiments/check_numbers.py [--only NAME ...] [--list]

``WRITEUPS`` below names, for each experiment, its texts (a file, or only the paragraphs of a file
that match a pattern) and the committed JSON those texts cite. The check pulls every number out
of each text and looks for it among the values of that JSON:

- every number in a summary (``summary.json``, ``gate.json``), and the mean and sample std of
  each of its lists of three or more;
- of each per-run JSON of ``experiments/evaluate_runs.py``: each policy's mean; the decision's
  cost (env steps, and as a fraction of T), each candidate's and confirmation's mean and 95 %
  interval, and a candidate's mean over its decision and confirmation episodes pooled; the
  served policy's median, minimum and median − mean over its episodes; the served default
  minus the last snapshot and minus the plain run of the same seed;
- over the runs of one task and method: the mean and sample std of the served default, of the
  last and of the best snapshot, and the mean decision cost;
- a write-up's own derivations (``derive``), named in its entry.

Per-episode arrays and the selection's diagnostics are left out: nothing quotes them, and they
would match almost any number. Values belong to their task (``Hopper-v5``): a paragraph that
names tasks, or else whose section heading does, is checked against those tasks' values (and
those of no one task) only.

A quoted number matches a value that, rounded to the digits printed, equals it (signs aside:
"loses by 200" quotes a difference of −200.2). Not checked: whole numbers below 100 (counts of
seeds, runs and episodes, ranks, seed and snapshot numbers), approximations written with ``~``,
numbers joined to a letter (``E8``, ``v3``, ``500k``, ``2x``, ``8.3e-4``), code (fenced blocks and
inline spans), and each entry's ``allow`` list, where every value says why it is not data. Exit
status 1, with each unmatched number and its line, if any number is not backed.

To add an experiment (E9): one more ``Writeup`` in ``WRITEUPS``, naming its README and JSON.
"""

from __future__ import annotations

import argparse
import bisect
import glob
import json
import math
import re
import statistics
import sys
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# per-episode arrays (and per-state matrices): not quoted, and dense enough to match anything
EPISODE_KEYS = frozenset(
    {"returns", "lengths", "seeds", "decision_seeds", "confirmation_seeds", "B", "E"}
)
SMALL = 100  # whole numbers below this are counts, ranks, seed or snapshot numbers: not checked


@dataclass(frozen=True)
class Writeup:
    """One experiment's texts and the committed JSON they cite."""

    name: str
    texts: tuple[tuple[str, str | None], ...]  # (path, None or a regex a paragraph must match)
    json: tuple[str, ...]  # globs under the repo root
    allow: dict[float, str] = field(default_factory=dict)  # value -> why it is not data
    # more values computed from the per-run JSON: (task or None, value) pairs
    derive: tuple[Callable[[list[dict]], Iterable[tuple[str | None, float]]], ...] = ()


def _fisher_two_sided(a: int, n1: int, b: int, n2: int) -> float:
    """Fisher's exact test on a of n1 against b of n2 (two-sided, summing tables as unlikely)."""
    k, n = a + b, n1 + n2

    def prob(x: int) -> float:
        return math.comb(n1, x) * math.comb(n2, k - x) / math.comb(n, k)

    observed = prob(a)
    xs = range(max(0, k - n2), min(k, n1) + 1)
    return min(1.0, sum(prob(x) for x in xs if prob(x) <= observed * (1 + 1e-9)))


HALFCHEETAH_FAILED_BELOW = 3000.0  # E8's README: a HalfCheetah episode "fails" below 3,000


def e8_failed_episodes(docs: list[dict]) -> Iterator[tuple[str, float]]:
    """HalfCheetah: Fisher's p for the averaging ensemble's failed episodes against the served
    default's, over all seeds' evaluation episodes."""
    env = "HalfCheetah-v5"
    failed = {"ensemble/average": [0, 0], "default": [0, 0]}
    for doc in docs:
        if doc["spec"]["env_id"] == env and doc["spec"]["method"] == "seerl":
            for policy, tally in failed.items():
                returns = doc["returns"][policy]
                tally[0] += sum(r < HALFCHEETAH_FAILED_BELOW for r in returns)
                tally[1] += len(returns)
    (a, n1), (b, n2) = failed.values()
    if n1 and n2:
        yield env, _fisher_two_sided(a, n1, b, n2)


def e9_minutes(docs: list[dict]) -> Iterator[tuple[str | None, float]]:
    """E9 quotes a run's times in minutes: its per-run JSON keeps seconds."""
    for doc in docs:
        for key in ("train_seconds", "eval_seconds"):
            if isinstance(doc.get(key), (int, float)):
                yield doc["spec"]["env_id"], doc[key] / 60


def e10_report_stds(docs: list[dict]) -> Iterator[tuple[str | None, float]]:
    """E10 quotes the spread of one episode's return: each policy's std over its report episodes."""
    for doc in docs:
        for returns in doc["returns"].values():
            if len(returns) > 1:
                yield doc["spec"]["env_id"], statistics.stdev(returns)


E10_ALLOW = {
    200.0: "a checkpoint of the fleet: the share after 200, 500 and 1,000 episodes",
    500.0: "a checkpoint of the fleet, and the start of its late window (episodes 500-1,000)",
    700000.0: "the first reset seed of the fleet's episodes",
    800000.0: "the first reset seed of the report episodes",
}


def e9_qp_weights(docs: list[dict]) -> Iterator[tuple[str | None, float]]:
    """E9 quotes the QP's weights (``selection.w``), which the selection's diagnostics keep."""
    for doc in docs:
        for w in (doc.get("selection") or {}).get("w") or []:
            yield doc["spec"]["env_id"], float(w)


E9_ALLOW = {
    2019: "the year of DER's paper",
    600_000: "first report reset seed",
    1_000_000: "first reset seed of the measured returns",
}

# seeds of the episodes, the bootstrap's resamples, the evaluation's episode count: settings
E8_ALLOW = {
    500_000: "first evaluation reset seed",
    500_029: "last MuJoCo evaluation reset seed",
    500_099: "last LunarLander evaluation reset seed",
    1_000_000: "first reset seed of the measured returns",
    2_000_000: "first reset seed of the decision",
    3_000_000: "first reset seed of the confirmation",
    20_000: "bootstrap resamples",
    100: "evaluation episodes per policy on LunarLander",
    3_000: "the return below which a HalfCheetah episode counts as failed",
}
E8_JSON = (
    "experiments/e8/summary.json",
    "experiments/e8/results/*.json",
    "experiments/e8/gate/gate.json",
    "experiments/e8/gate/results/*.json",
    # E8's README sets its runs beside E2's (the alpha0 rule)
    "experiments/e2/summary.json",
    "experiments/e2/results-alpha2/*.json",
)
WRITEUPS = (
    Writeup(
        "e8",
        texts=(
            ("experiments/e8/README.md", None),
            ("experiments/README.md", r"\bE8\b|\bgate\b"),
            ("README.md", r"experiments/e8/"),
        ),
        json=E8_JSON,
        allow=E8_ALLOW,
        derive=(e8_failed_episodes,),
    ),
    Writeup(
        "gate",
        texts=(("experiments/e8/gate/gate.md", None),),
        json=("experiments/e8/gate/gate.json", "experiments/e8/gate/results/*.json"),
    ),
    Writeup(
        "e9",
        texts=(("experiments/e9/README.md", None), ("README.md", r"Atari 100k")),
        json=("experiments/e9/summary.json", "experiments/e9/results/*.json"),
        allow=E9_ALLOW,
        derive=(e9_minutes, e9_qp_weights),
    ),
    Writeup(
        "e10",
        texts=(("experiments/e10/README.md", None),),
        json=(
            "experiments/e10/summary.json",
            "experiments/e10/results/LunarLander*.json",
            "experiments/e10/results/rank_by.json",
            "experiments/e10/results/simulated-*.json",
            "benchmarks/results/auto.json",
        ),
        allow=E10_ALLOW,
        derive=(e10_report_stds,),
    ),
)


# ---------------------------------------------------------------------------------------------
# candidates


def _numbers(values: Iterable) -> list[float]:
    return [float(v) for v in values if isinstance(v, int | float) and not isinstance(v, bool)]


def _spread(values: list[float]) -> Iterator[float]:
    if len(values) > 1:
        yield statistics.fmean(values)
        yield statistics.stdev(values)


ENV_ID = re.compile(r"^[\w/]+-v\d+$")  # a key or field naming a task: "LunarLander-v3"
Tagged = Iterator[tuple[str | None, float]]  # (the task a value belongs to, or None; the value)


def leaves(node, key: str = "", env: str | None = None) -> Tagged:
    """Every number in ``node`` and the mean and std of its lists of three or more, each with
    the task it belongs to (a key such as ``"Hopper-v5"`` or an ``env`` field above it)."""
    if isinstance(node, dict):
        named = node.get("env") or node.get("env_id")
        env = named if isinstance(named, str) else env
        for k, v in node.items():
            yield from leaves(v, k, k if ENV_ID.match(k) else env)
    elif isinstance(node, list):
        if key in EPISODE_KEYS and all(isinstance(v, int | float | list) for v in node):
            return
        numbers = _numbers(node)
        if numbers and len(numbers) == len(node):
            yield from ((env, v) for v in numbers)
            if len(numbers) > 2:  # a pair is an interval, not a sample
                yield from ((env, v) for v in _spread(numbers))
        else:
            for v in node:
                yield from leaves(v, key, env)
    elif isinstance(node, int | float) and not isinstance(node, bool):
        yield env, float(node)


def _is_run(doc: dict) -> bool:
    return isinstance(doc, dict) and {"spec", "mean", "returns"} <= doc.keys()


def run_values(doc: dict, plain: dict | None) -> Iterator[float]:
    """What a per-run JSON of ``experiments/evaluate_runs.py`` yields: each policy's mean; of the
    decision, its cost and each candidate's and confirmation's mean and 95 % interval (not the
    selection's diagnostics, weights or timings: a write-up does not quote them, and they would
    match almost any small number); the served policy's median, minimum and median − mean."""
    yield from _numbers(doc["mean"].values())
    returns = doc["returns"].get("default")  # what the run serves (its one policy, if plain)
    if returns:
        median = statistics.median(returns)
        yield from (median, min(returns), median - statistics.fmean(returns))
    decision = doc.get("decision") or {}
    if decision.get("env_steps"):
        yield float(decision["env_steps"])
    for entry in decision.get("candidates", []) + decision.get("confirmation", []):
        yield from _numbers([entry["mean"], *entry.get("ci95", [])])
    candidates = {c["name"]: c for c in decision.get("candidates", [])}
    for c in decision.get("confirmation", []):
        if c["name"] in candidates:
            d = candidates[c["name"]]
            yield (d["mean"] * d["episodes"] + c["mean"] * c["episodes"]) / (
                d["episodes"] + c["episodes"]
            )
    if decision.get("env_steps") and doc["spec"].get("timesteps"):
        yield decision["env_steps"] / doc["spec"]["timesteps"]
    mean = doc["mean"]
    last = mean.get(f"member/{doc.get('last_member')}")
    if "default" in mean and last is not None:
        yield mean["default"] - last
    if plain is not None and plain is not doc and "default" in mean and "default" in plain["mean"]:
        yield mean["default"] - plain["mean"]["default"]


def group_values(runs: list[dict]) -> Iterator[float]:
    """Over the runs of one task and method: the mean and std of the served default, the last
    and the best snapshot, and the decision's cost."""
    scores: dict[str, list[float]] = {}
    for doc in runs:
        mean = doc["mean"]
        members = [v for k, v in mean.items() if k.startswith("member/")]
        named = {"default": mean.get("default")}
        if members:
            named["best snapshot"] = max(members)
        named["last snapshot"] = mean.get(f"member/{doc.get('last_member')}")
        for k, v in named.items():
            if v is not None:
                scores.setdefault(k, []).append(float(v))
    for values in scores.values():
        if len(values) == len(runs):
            yield from _spread(values)
    steps = [d["decision"]["env_steps"] for d in runs if (d.get("decision") or {}).get("env_steps")]
    if steps:
        yield statistics.fmean(steps)
        timesteps = runs[0]["spec"].get("timesteps")
        if timesteps:
            yield statistics.fmean(steps) / timesteps


def load_docs(patterns: Iterable[str], root: Path = ROOT) -> list[tuple[str, dict]]:
    """(folder, document) of every JSON file the globs match; a glob matching none is an error."""
    docs = []
    for pattern in patterns:
        paths = sorted(glob.glob(str(root / pattern)))
        if not paths:
            raise FileNotFoundError(f"no committed JSON matches {pattern}")
        docs += [(str(Path(p).parent), json.loads(Path(p).read_text())) for p in paths]
    return docs


def candidates(writeup: Writeup, root: Path = ROOT) -> dict[str | None, list[float]]:
    """Every value the write-up's numbers may come from, as sorted absolute values per task
    (``None``: values that belong to no one task)."""
    docs = load_docs(writeup.json, root)
    runs = [(folder, d) for folder, d in docs if _is_run(d)]
    # runs are paired and grouped within one folder: E2's 2x runs are not its 1x runs
    plain = {
        (folder, d["spec"]["env_id"], d["spec"]["algo"], d["spec"]["seed"]): d
        for folder, d in runs
        if d["spec"].get("method") == "plain"
    }
    tagged: list[tuple[str | None, float]] = []
    for _, doc in docs:
        if not _is_run(doc):
            tagged += leaves(doc)
    groups: dict[tuple, list[dict]] = {}
    for folder, doc in runs:
        spec = doc["spec"]
        pair = plain.get((folder, spec["env_id"], spec["algo"], spec["seed"]))
        tagged += ((spec["env_id"], v) for v in run_values(doc, pair))
        groups.setdefault((folder, spec["env_id"], spec["algo"], spec["method"]), []).append(doc)
    for (_, env, _, _), group in groups.items():
        tagged += ((env, v) for v in group_values(group))
    for derive in writeup.derive:
        tagged += derive([d for _, d in runs])
    values: dict[str | None, list[float]] = {}
    for env, v in tagged:
        if math.isfinite(v):
            values.setdefault(env, []).append(abs(v))
    return {env: sorted(vs) for env, vs in values.items()}


# ---------------------------------------------------------------------------------------------
# numbers in the texts

# a number: not joined to a word, nor the tail of one ("2.9.2"); "500,000..500,099" is two
NUMBER = re.compile(
    r"(?<![\w,])(?<!\d\.)[−-]?(?>\d{1,3}(?:,\d{3})+|\d+)(?>\.\d+)?(?![\w]|\.\d|,\d{3})",
)
APPROX = re.compile(r"~\s*[−-]?[\d.,]+(?:\s*[–-]\s*[−-]?[\d.,]+)?")
CODE = re.compile(r"```.*?```|`[^`\n]*`", re.S)


def _blank(match: re.Match) -> str:
    return re.sub(r"[^\n]", " ", match.group())  # the same lines, so line numbers hold


@dataclass(frozen=True)
class Quote:
    path: str
    line: int
    text: str  # the number as printed
    value: float
    digits: int  # digits after the point
    scope: frozenset[str]  # the tasks its paragraph (or else its section) names; empty: any


@dataclass(frozen=True)
class Unit:
    line: int  # its first line
    body: str
    headings: str  # the section headings above it


def units(text: str, select: str | None) -> Iterator[Unit]:
    """Each paragraph, heading or table row that ``select`` matches (code blanked out)."""
    lines = CODE.sub(_blank, text).split("\n")
    headings: dict[int, str] = {}
    block: list[tuple[int, str]] = []

    def unit(first: int, body: str) -> Iterator[Unit]:
        if select is None or re.search(select, body):
            yield Unit(first, body, " ".join(headings[k] for k in sorted(headings)))

    def flush() -> Iterator[Unit]:
        if block:
            yield from unit(block[0][0], "\n".join(t for _, t in block))
        block.clear()

    for number, line in enumerate(lines, 1):
        stripped = line.strip()
        if stripped.startswith("#"):
            yield from flush()
            level = len(stripped) - len(stripped.lstrip("#"))
            headings = {k: v for k, v in headings.items() if k < level}
            headings[level] = stripped
            yield from unit(number, line)
        elif not stripped or stripped.startswith("|"):
            yield from flush()
            if stripped:
                yield from unit(number, line)  # a table row is a unit of its own
        else:
            block.append((number, line))
    yield from flush()


def _named(text: str, envs: Iterable[str]) -> frozenset[str]:
    """The tasks ``text`` names, by their id or their name without the version."""
    out = set()
    for env in envs:
        name = env.split("/")[-1].rsplit("-v", 1)[0]
        if re.search(rf"(?<![\w]){re.escape(name)}(?![a-z])", text):
            out.add(env)
    return frozenset(out)


def quotes(path: str, text: str, select: str | None, envs: Iterable[str] = ()) -> Iterator[Quote]:
    envs = [e for e in envs if e is not None]
    for u in units(text, select):
        scope = _named(u.body, envs) or _named(u.headings, envs)
        body = APPROX.sub(_blank, u.body)
        for m in NUMBER.finditer(body):
            printed = m.group()
            plain = printed.replace("−", "-").replace(",", "")
            value = float(plain)
            digits = len(plain.split(".")[1]) if "." in plain else 0
            if digits == 0 and abs(value) < SMALL:
                continue
            line = u.line + body.count("\n", 0, m.start())
            yield Quote(path, line, printed, value, digits, scope)


def _found(values: list[float], target: float, tol: float) -> bool:
    i = bisect.bisect_left(values, target - tol)
    return i < len(values) and values[i] <= target + tol


def backed(quote: Quote, values: dict[str | None, list[float]], allow: dict[float, str]) -> bool:
    """Whether a value of the quote's tasks (or of none) rounds to the quoted number."""
    if quote.digits == 0 and abs(quote.value) in allow:
        return True
    target, tol = abs(quote.value), 0.5 * 10.0**-quote.digits + 1e-9
    pools = [
        vs for env, vs in values.items() if env is None or not quote.scope or env in quote.scope
    ]
    return any(_found(vs, target, tol) for vs in pools)


def writeup_quotes(
    writeup: Writeup, values: dict, root: Path = ROOT, texts: dict[str, str] | None = None
) -> list[Quote]:
    out = []
    for path, select in writeup.texts:
        text = texts[path] if texts and path in texts else (root / path).read_text()
        out += quotes(path, text, select, values)
    return out


def check(writeup: Writeup, root: Path = ROOT, texts: dict[str, str] | None = None) -> list[Quote]:
    """The numbers of ``writeup``'s texts that no candidate backs (``texts`` overrides files)."""
    values = candidates(writeup, root)
    return [
        q
        for q in writeup_quotes(writeup, values, root, texts)
        if not backed(q, values, writeup.allow)
    ]


def main(argv: list[str] | None = None) -> int:
    first, _, rest = __doc__.partition("\n\n")
    parser = argparse.ArgumentParser(
        description=first,
        epilog=rest.split("\n\n", 1)[1],  # what is checked, and how
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    names = [w.name for w in WRITEUPS]
    parser.add_argument("--only", nargs="+", metavar="NAME", choices=names, help=f"of {names}")
    parser.add_argument("--list", action="store_true", help="print every number checked")
    args = parser.parse_args(argv)
    unbacked_total = 0
    for writeup in WRITEUPS:
        if args.only and writeup.name not in args.only:
            continue
        values = candidates(writeup)
        found = writeup_quotes(writeup, values)
        unbacked = [q for q in found if not backed(q, values, writeup.allow)]
        for q in found if args.list else unbacked:
            mark = "not backed" if q in unbacked else "ok"
            print(f"{q.path}:{q.line}: {q.text} {mark}")
        print(
            f"{writeup.name}: {len(found) - len(unbacked)} of {len(found)} numbers found in or "
            f"computed from {', '.join(writeup.json)}"
        )
        unbacked_total += len(unbacked)
    return 1 if unbacked_total else 0


if __name__ == "__main__":
    sys.exit(main())
