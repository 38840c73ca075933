"""The core imports no file-format, bag or plotting library, nor the adapters (DESIGN §2).

Checked on the source (every import statement of every core module), since third-party packages may
import such libraries themselves (numba reads its config through PyYAML when it is installed).
"""

import ast
from pathlib import Path

import reefmap

CORE = ["geometry", "mapping", "pipeline", "sim", "eval", "ranging"]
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
}
ADAPTERS = {"reefmap.io", "reefmap.viz", "reefmap.cli", "reefmap.bench", "reefmap.peers"}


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
