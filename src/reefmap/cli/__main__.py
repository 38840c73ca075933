import sys

from reefmap.cli import main

sys.exit(main())
