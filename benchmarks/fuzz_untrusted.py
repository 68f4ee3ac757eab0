"""Fuzz the reply parser and the reward-code validator with many generated inputs and print the counts.

    python benchmarks/fuzz_untrusted.py --examples 10000

Runs the properties of tests/test_fuzz_untrusted.py (each input: no crash, promised shape and values, time
linear in the size) with ``--examples`` inputs per property; a failing property stops with Hypothesis's
minimal example. Prints, per function under test, the inputs tried, their total size and the slowest one.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--examples", type=int, default=10_000, help="inputs per property (default 10000)")
    args = parser.parse_args()
    os.environ["MAPL_FUZZ_EXAMPLES"] = str(args.examples)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from tests import test_fuzz_untrusted as fuzz

    failures = 0
    properties = sorted(n for n in dir(fuzz) if n.startswith("test_") and hasattr(getattr(fuzz, n), "hypothesis"))
    for name in properties:
        started = time.perf_counter()
        try:
            getattr(fuzz, name)()
            outcome = "passed"
        except Exception as exc:  # report every property, then fail
            failures += 1
            outcome = f"FAILED: {type(exc).__name__}: {str(exc)[:300]}"
        print(f"{name}: {args.examples} examples, {time.perf_counter() - started:.1f} s, {outcome}")
    for fn, s in sorted(fuzz.STATS.items()):
        print(
            f"{fn}: {s['inputs']} inputs, {s['chars'] / 1e6:.1f} M characters, 0 crashes, 0 wrong outputs"
            if not failures
            else f"{fn}: {s['inputs']} inputs, {s['chars'] / 1e6:.1f} M characters",
        )
        print(f"    slowest: {s['worst_s'] * 1e3:.1f} ms for {s['worst_chars']} characters")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
