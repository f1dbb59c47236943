"""Run every hostile case against one or two checkouts and print the README's markdown table.

    python -m tests.bridge.hostile.measure --before /tmp/before --after . > table.md

Each case runs ``swarmcover validate`` in a child process (`cases.run_validate`: 20 s budget,
1.5 GiB address space), one case at a time.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from tests.bridge.hostile.cases import Outcome, case_builders, run_validate


def measure(root: Path) -> dict[str, Outcome]:
    out: dict[str, Outcome] = {}
    for name, build in case_builders().items():
        with tempfile.TemporaryDirectory() as folder:
            out[name] = run_validate(build(Path(folder)), root=root)
    return out


def _cell(o: Outcome) -> str:
    return o.summary.replace("|", "\\|")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--before", type=Path)
    parser.add_argument("--after", type=Path)
    parser.add_argument("--json", type=Path, help="also write the raw outcomes here")
    parser.add_argument("--before-json", type=Path, help="take the 'before' outcomes from an earlier --json")
    args = parser.parse_args()
    runs = {label: measure(root.resolve()) for label, root in (("before", args.before), ("after", args.after)) if root}
    if args.before_json:
        earlier = json.loads(args.before_json.read_text(encoding="utf-8"))["before"]
        runs = {"before": {n: Outcome(**o) for n, o in earlier.items()}, **runs}
    labels = list(runs)
    head = "| case | " + " | ".join(f"{lb} | {lb} s | {lb} MiB" for lb in labels) + " |"
    print(head)
    print("|" + "---|" * (1 + 3 * len(labels)))
    for name in case_builders():
        cells = []
        for lb in labels:
            o = runs[lb][name]
            cells += [_cell(o), f"{o.seconds:.1f}", f"{o.peak_mb:.0f}"]
        print(f"| {name} | " + " | ".join(cells) + " |")
    if args.json:
        raw = {lb: {n: vars(o) for n, o in r.items()} for lb, r in runs.items()}
        args.json.write_text(json.dumps(raw, indent=1), encoding="utf-8")


if __name__ == "__main__":
    main()
