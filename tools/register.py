"""Register this checkout as the package ``stereo_refraction`` for the tools' scripts.

The plugin folder is registered by path (whatever the clone's folder is called) and
never put on ``sys.path``: its ``processing`` subpackage would shadow QGIS's own.
"""
import importlib.util
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def register_package():
    """Import the checkout as ``stereo_refraction`` (once)."""
    if "stereo_refraction" not in sys.modules:
        spec = importlib.util.spec_from_file_location(
            "stereo_refraction", os.path.join(ROOT, "__init__.py"),
            submodule_search_locations=[ROOT])
        module = importlib.util.module_from_spec(spec)
        sys.modules["stereo_refraction"] = module
        spec.loader.exec_module(module)
    sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != ROOT]
    return sys.modules["stereo_refraction"]
