"""numba's compiled cache follows every source a kernel inlines, not only the kernel's own file."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

from vehicle_models import jit

ROOT = Path(__file__).resolve().parents[1]

# contact_wrench (contact.py) calls frames.rot_b2n: numba alone keys its cache on contact.py only
PROBE = """
import numpy as np
from vehicle_models.contact import contact_wrench
x = np.zeros(20); x[2] = 0.05; x[6] = 1.0
print(repr(contact_wrench(x, np.array([[0.0, 0.0, 0.1, 0.0]]), 1.0, 1000.0, 10.0, 0.5, 1.0,
                          1000.0, 10.0, 0.002, 18, np.zeros(20))[2]))
"""


def _probe(tree: Path, cache: Path) -> float:
    env = dict(os.environ, PYTHONPATH=str(tree), VTOL_SITL_CACHE=str(cache))
    env.pop("NUMBA_CACHE_DIR", None)
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, cwd=tree, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    return float(out.stdout.strip().splitlines()[-1])


def test_a_changed_helper_in_another_file_is_compiled_again(tmp_path):
    tree = tmp_path / "src"
    shutil.copytree(ROOT / "vehicle_models", tree / "vehicle_models",
                    ignore=shutil.ignore_patterns("__pycache__"))
    cache = tmp_path / "cache"
    before = _probe(tree, cache)            # compiles and caches
    assert _probe(tree, cache) == before    # from the cache
    frames = tree / "vehicle_models" / "frames.py"
    text = frames.read_text()
    row = "2.0 * (a * c - w * b) * x + 2.0 * (b * c + w * a) * y + (1.0 - 2.0 * (a * a + b * b)) * z,"
    assert text.count(row) == 1             # rot_b2n's down component
    frames.write_text(text.replace(row, row[:-1] + " * 2.0,"))
    after = _probe(tree, cache)
    # the contact point now reaches twice as deep: the spring force is not the old one
    assert after != before
    assert len(list((cache / "numba").iterdir())) == 2


def test_the_digest_covers_jitted_files_and_only_them(tmp_path):
    tree = tmp_path / "src"
    shutil.copytree(ROOT / "vehicle_models", tree / "vehicle_models",
                    ignore=shutil.ignore_patterns("__pycache__"))
    (tree / "sitl").mkdir()
    (tree / "sitl" / "kernel.py").write_text("from vehicle_models.jit import jit\n")
    (tree / "sitl" / "cli.py").write_text("print('no jit here')\n")
    (tree / "sitl" / "runner.py").write_text("from vehicle_models.jit import cache_root\n")
    names = {p.relative_to(tree).as_posix() for p in jit.jitted_sources(tree)}
    assert {"vehicle_models/jit.py", "vehicle_models/frames.py", "vehicle_models/contact.py",
            "sitl/kernel.py"} <= names and not {"sitl/cli.py", "sitl/runner.py"} & names
    d0 = jit.source_digest(tree)
    (tree / "sitl" / "cli.py").write_text("print('still no jit')\n")
    assert jit.source_digest(tree) == d0
    (tree / "sitl" / "kernel.py").write_text("from vehicle_models.jit import jit\nX = 1\n")
    assert jit.source_digest(tree) != d0
