import os
import sys

sys.path.insert(0, os.path.dirname(__file__))  # tests/estimate/estimate_scene.py (a unique module name)
from estimate_scene import hoi_scene  # noqa: E402,F401  (the fixture)
