"""Print the results tables README quotes, from experiment directories (one per engine).

    hemsmc experiment --engine native --out out/experiment-native
    hemsmc experiment --engine numpy --out out/experiment-numpy
    python3 bench/results_table.py out/experiment-native out/experiment-numpy

Each directory also holds the same text as results.md (written by the experiment).
"""
import sys
from pathlib import Path

from hemsmc.host.report.readme import tables_of


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    for i, d in enumerate(argv):
        if not (Path(d) / "summary.json").exists():
            print(f"results_table: {d}: no summary.json there (run hemsmc experiment --out {d})", file=sys.stderr)
            return 2
        print(("\n" if i else "") + tables_of(Path(d)), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
