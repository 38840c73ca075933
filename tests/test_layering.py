"""The core imports no file-format, bag or plotting library, nor the adapters (DESIGN §2).

Checked on the source (every import statement of every core module), since third-party packages may
import such libraries themselves (numba reads its config through PyYAML when it is installed).
"""

import ast
from pathlib import Path

import reefmap

CORE = ["geometry", "mapping", "pipeline", "sim", "eval", "ranging", "planning"]
CORE_FILES = ["config.py"]
FORBIDDEN = {
    "yaml",
    "cv2",
    "matplotlib",
    "rosbags",
    "rasterio",
    "PIL",
    "imageio",
    "h5py",
    "rerun",
    "octomap",
    "open3d",
    "ray",
}
ADAPTERS = {"reefmap.io", "reefmap.viz", "reefmap.cli", "reefmap.bench", "reefmap.peers", "reefmap.cluster"}


def _imports(path: Path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module


def test_core_imports_no_io_plotting_or_adapter_module():
    root = Path(reefmap.__file__).parent
    files = [f for pkg in CORE if (root / pkg).is_dir() for f in (root / pkg).rglob("*.py")]
    files += [root / f for f in CORE_FILES]
    assert len(files) > 10
    offenders = []
    for path in files:
        for name in _imports(path):
            top = name.split(".")[0]
            if top in FORBIDDEN or any(name == a or name.startswith(a + ".") for a in ADAPTERS):
                offenders.append(f"{path.relative_to(root)} imports {name}")
    assert not offenders, "\n".join(offenders)


def test_every_package_exports_what_its_all_names_and_has_a_docstring():
    import importlib
    import pkgutil

    packages = [m.name for m in pkgutil.walk_packages(reefmap.__path__, "reefmap.") if m.ispkg]
    assert {"reefmap.ranging.network", "reefmap.ranging.motion"} <= set(packages)
    for name in packages:
        module = importlib.import_module(name)
        assert (module.__doc__ or "").strip(), f"{name} has no docstring"
        missing = [n for n in getattr(module, "__all__", []) if not hasattr(module, n)]
        assert not missing, f"{name}.__all__ names {missing}, which it does not define"


def test_the_ranging_package_and_the_network_package_import_without_torch():
    import subprocess
    import sys

    code = "import sys, reefmap.ranging, reefmap.ranging.network, reefmap.ranging.motion; print('torch' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout == "False\n"
