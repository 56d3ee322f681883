"""Inside Blender: start, reset to an empty scene, report the version (measures start-up)."""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import _bcommon as bc  # noqa: E402

bc.main(lambda a: {})
