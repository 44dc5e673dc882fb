#!/usr/bin/env python3
"""Fuzz harness: the candump target of fuzz_targets.py (atheris, or --plain over a corpus).

python fuzz/fuzz_candump.py --plain --iterations 2000 [CORPUS_DIR]    # bounded, no atheris needed
python fuzz/fuzz_candump.py -runs=20000 -artifact_prefix=out/fuzz/ [CORPUS_DIR]   # atheris
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import fuzz_targets as ft

if __name__ == "__main__":
    sys.exit(ft.harness_main("candump", ft.candump_one))
