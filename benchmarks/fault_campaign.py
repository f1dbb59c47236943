"""The fault campaign as a script: ``python benchmarks/fault_campaign.py [--quick] --out DIR``.

The same as ``swarmcover faults`` (`bridge.apps.faults.run_campaign`): every fault flown through the
built-in simulator over UDP on 127.0.0.1, ground truth measured in the simulator, a Markdown
summary table printed and written to ``DIR/campaign.md`` (figures in ``DIR/campaign.json``).
About a minute per case on the 2-core development machine.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bridge.apps.fault_cases import fault_cases  # noqa: E402
from bridge.apps.faults import run_campaign, summary_table  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    """Run the campaign; exit status 1 when any run broke a bound."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/faults"))
    parser.add_argument("--quick", action="store_true", help="only the quick cases")
    parser.add_argument("--runs", type=int, default=1, help="runs per case (seeds 0..runs-1)")
    parser.add_argument("--case", action="append", default=[], choices=[c.name for c in fault_cases()])
    parser.add_argument("--base-port", type=int, default=15400)
    args = parser.parse_args(argv)
    results = run_campaign(args.out, quick=args.quick, runs=args.runs, only=tuple(args.case), base_port=args.base_port)
    print(summary_table(results))
    return 0 if all(r.ok for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
