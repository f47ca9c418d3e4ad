# SPDX-License-Identifier: GPL-3.0-or-later
"""Run the test suite inside a Blender binary.

    blender --background --factory-startup --python blender_tests/run.py [-- PYTEST ARGS]

Exits with pytest's exit code (non-zero on any failure), so CI can rely on it.
"""

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
os.environ.setdefault("PYTHONDONTWRITEBYTECODE", "1")
sys.dont_write_bytecode = True

try:
    import pytest
except ImportError:  # Debian's Blender uses the system Python: its packages live in dist-packages
    sys.path.append("/usr/lib/python3/dist-packages")
    import pytest

args = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
# Run the whole suite unless a test path was given.
given = any(not a.startswith("-") and Path(a.split("::")[0]).exists() for a in args)
paths = [] if given else [str(ROOT / "blender_tests")]
code = int(pytest.main(["--rootdir", str(ROOT), "-c", str(ROOT / "pyproject.toml"), *paths, *args]))
# os._exit: Blender swallows SystemExit from --python scripts on some versions; this always works.
sys.stdout.flush()
sys.stderr.flush()
os._exit(code)
