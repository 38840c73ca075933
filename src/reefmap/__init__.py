"""reefmap: close-proximity underwater terrain mapping from a monocular camera.

The core packages (`geometry`, `mapping`, `ranging`, `sim`, `pipeline`, `eval`) import no
file-format, bag or plotting library; only the adapters (`io`, `viz`, `cli`) do.
"""

import logging

__version__ = "0.1.0"

logging.getLogger(__name__).addHandler(logging.NullHandler())
