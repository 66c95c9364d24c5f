"""Re-evaluate every shipped model that has an eval.json on the 25 test maps, as `dmarl eval` does, and compare
every per-map field with the file: a refactor that changes behaviour shows here. Prints one line per model and
exits 1 on any difference. Usage: .venv/bin/python scripts/check_shipped_evals.py [models/NAME ...]"""

import sys
from pathlib import Path

from dmarl_tools.check_models import check, shipped_models

if __name__ == "__main__":
    models = [Path(a) for a in sys.argv[1:]] or shipped_models()
    bad = {str(m): d for m in models if (d := check(m))}
    for m, d in bad.items():
        print(m, *d[:5], sep="\n  ")
    sys.exit(1 if bad else 0)
