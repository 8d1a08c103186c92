"""``python -m bench.fuzz.run --cases 2000 --command reconstruct|batch|segment|prepare``: generated inputs
(bench/fuzz/cases.py) through one command in this process; prints the cases tried, clean refusals, valid
results, tracebacks and earlier files changed, and the first few cases that were neither.
``--command filesystem --cases 500``: the file-system generator (bench/fuzz/filesystem.py) through batch."""
from __future__ import annotations

import argparse
import collections
import sys
import tempfile
import time
import warnings
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tests"))  # helpers.make_building: prepare's synthetic source


def fuzz(command: str, cases: int, root: Path, network: bool = True, seed: int = 0) -> dict:
    """Run ``cases`` generated cases of ``command``; the counts and the first few bad ones."""
    from hypothesis import HealthCheck, Phase, given, seed as fixed_seed, settings, strategies as st

    from bench.fuzz.cases import CASES, run_cli

    counts, bad = collections.Counter(), []

    @fixed_seed(seed)
    @settings(max_examples=cases, phases=[Phase.generate], deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(st.data())
    def one(data):
        argv, earlier, outputs = data.draw(CASES[command](root, network))
        outcome = run_cli(argv, earlier, outputs)
        counts["cases"] += 1
        counts[outcome.kind] += 1
        counts["earlier files changed"] += len(outcome.changed)
        if outcome.kind not in ("refused", "valid") or outcome.changed:
            bad.append((argv, outcome))

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        one()
    return {"counts": counts, "bad": bad}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.fuzz.run", description=__doc__)
    parser.add_argument("--command", required=True, choices=("reconstruct", "batch", "segment", "prepare", "filesystem"))
    parser.add_argument("--cases", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--show", type=int, default=5, help="bad cases to print in full")
    parser.add_argument("--first", type=int, default=0, help="filesystem: the first case's number (one case re-runs "
                                                             "alone with --first K --cases 1)")
    args = parser.parse_args(argv)
    started = time.monotonic()
    if args.command == "filesystem":
        from bench.fuzz import filesystem

        with tempfile.TemporaryDirectory(prefix="fuzz-filesystem-") as root:
            return filesystem.main(args.cases, args.seed, args.show, Path(root), args.first)
    with tempfile.TemporaryDirectory(prefix="fuzz-") as root:
        result = fuzz(args.command, args.cases, Path(root), seed=args.seed)
    counts = result["counts"]
    print(f"{args.command}: {counts['cases']} cases tried, {counts['refused']} clean refusals, {counts['valid']} "
          f"valid results, {counts['traceback']} tracebacks, {counts['earlier files changed']} earlier files "
          f"changed; other: {sum(v for k, v in counts.items() if k.startswith(('exit', 'long')))} "
          f"({time.monotonic() - started:.0f} s)")
    for argv_, outcome in result["bad"][:args.show]:
        print(f"--- {outcome.kind}: {' '.join(argv_)}\n{outcome.error or outcome.stderr}"
              f"{'changed: ' + ', '.join(outcome.changed) if outcome.changed else ''}")
    return 0 if not result["bad"] else 1


if __name__ == "__main__":
    sys.exit(main())
