"""The hostile-file suite imports the shared mesh writers of tests/ (tests/meshfiles.py)."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
