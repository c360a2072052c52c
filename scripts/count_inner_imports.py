"""Count the import statements inside functions in the package code (issue 21), by the
top-level module they import.

    python scripts/count_inner_imports.py [ROOT]
"""

from __future__ import annotations

import ast
import sys
from collections import Counter
from pathlib import Path

PACKAGES = ("delta4_env", "baselines", "agents")


def inner_imports(root: Path) -> Counter:
    counts: Counter = Counter()
    for package in PACKAGES:
        for path in (root / package).rglob("*.py"):
            tree = ast.parse(path.read_text())
            for func in ast.walk(tree):
                if not isinstance(func, ast.FunctionDef | ast.AsyncFunctionDef):
                    continue
                for node in ast.walk(func):
                    if isinstance(node, ast.Import):
                        counts.update(a.name.split(".")[0] for a in node.names)
                    elif isinstance(node, ast.ImportFrom):
                        counts[(node.module or ".").split(".")[0]] += 1
    return counts


def main() -> None:
    root = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parents[1]
    counts = inner_imports(root)
    print(f"{sum(counts.values())} imports inside functions")
    for name, n in counts.most_common():
        print(f"  {name}: {n}")


if __name__ == "__main__":
    main()
