"""The project installs as a wheel and every package imports from the installed copy."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ["gimwarp", "kernels", "terrains", "assets"]


def test_wheel_installs_and_imports(tmp_path):
    wheel_dir, site = tmp_path / "wheel", tmp_path / "site"
    pip = [sys.executable, "-m", "pip", "-q", "--disable-pip-version-check"]
    subprocess.run(
        [*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", wheel_dir, ROOT], check=True, cwd=tmp_path
    )
    (wheel,) = wheel_dir.glob("gimwarp-*.whl")
    subprocess.run([*pip, "install", "--no-deps", "--target", site, wheel], check=True, cwd=tmp_path)
    code = (
        "import importlib, pathlib\n"
        f"for name in {PACKAGES!r}:\n"
        "    mod = importlib.import_module(name)\n"
        f"    assert pathlib.Path(mod.__file__).is_relative_to({str(site)!r}), mod.__file__\n"
        "from assets import go2\n"
        "assert go2.GO2_XML.is_file(), go2.GO2_XML\n"
        "import mujoco; mujoco.MjModel.from_xml_path(str(go2.GO2_XML))\n"
    )
    # Run from an empty folder with only the installed copy on the path (no checkout).
    env = {**os.environ, "PYTHONPATH": str(site), "PYTHONSAFEPATH": "1"}
    subprocess.run([sys.executable, "-c", code], check=True, cwd=tmp_path, env=env)
