"""`sweeps.engine.prefetch`: imports in a background thread (the file's modules of `reachset
sets`, while its executables load)."""

import subprocess
import sys

SCRIPT = """
import sys
from sweeps.engine.prefetch import prefetch
assert "colorsys" not in sys.modules
prefetch("no_such_module_of_reachset", "colorsys").join()  # stops at the first failure
assert "colorsys" not in sys.modules
prefetch("colorsys", "no_such_module_of_reachset").join()
assert "colorsys" in sys.modules
print("ok")
"""


def test_prefetch_imports_in_order_and_leaves_failures_to_the_caller():
    done = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr[-2000:]
