"""Test set-up: register the plugin folder as the package ``stereo_refraction``.

The clone may have any folder name, so the package is registered by path; the
plugin folder itself never goes on ``sys.path`` (its ``processing`` subpackage would
shadow QGIS's own).  QGIS fixtures create the one QgsApplication of the process and
hand it to pytest-qt as ``qapp``.
"""
import importlib.util
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")


def _register_package():
    if "stereo_refraction" in sys.modules:
        return
    spec = importlib.util.spec_from_file_location(
        "stereo_refraction", os.path.join(ROOT, "__init__.py"),
        submodule_search_locations=[ROOT])
    module = importlib.util.module_from_spec(spec)
    sys.modules["stereo_refraction"] = module
    spec.loader.exec_module(module)


_register_package()


def _register_helpers():
    """tests/dsm_testing.py as the module ``dsm_testing`` (what the DSM tests share)."""
    if "dsm_testing" in sys.modules:
        return
    spec = importlib.util.spec_from_file_location(
        "dsm_testing", os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                    "dsm_testing.py"))
    module = importlib.util.module_from_spec(spec)
    sys.modules["dsm_testing"] = module
    spec.loader.exec_module(module)


_register_helpers()
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != ROOT]

import pytest  # noqa: E402



_KEEP = []


@pytest.fixture(scope="session")
def qgis_app():
    """The process's single QgsApplication, with Processing initialised and our
    provider registered.  Imports qgis here so core tests never need it; when QGIS
    is missing this fails (never skips)."""
    sys.path.append("/usr/share/qgis/python/plugins")
    from qgis.core import QgsApplication

    app = QgsApplication.instance()
    if app is None:
        app = QgsApplication([], True)
        app.initQgis()
    from processing.core.Processing import Processing

    Processing.initialize()
    from stereo_refraction.processing.provider import StereoRefractionProvider

    registry = QgsApplication.processingRegistry()
    if registry.providerById("stereorefraction") is None:
        provider = StereoRefractionProvider()
        registry.addProvider(provider)
        _KEEP.append(provider)  # the Python wrapper must outlive the session
    yield app


@pytest.fixture
def qgis_process(tmp_path):
    """Run /usr/bin/qgis_process.bin as a user would: a temporary HOME (a fresh
    profile), QGIS_PLUGINPATH holding a link ``stereo_refraction`` to this checkout,
    the plugin enabled, offscreen.  Returns subprocess.run's result (text)."""
    import subprocess

    def run(*args, home=None):
        home = home or tmp_path
        env = dict(os.environ, HOME=str(home), QT_QPA_PLATFORM="offscreen")
        plugins = home / "plugins"
        plugins.mkdir(exist_ok=True)
        link = plugins / "stereo_refraction"
        if not link.exists():
            link.symlink_to(ROOT)
        env["QGIS_PLUGINPATH"] = str(plugins)
        subprocess.run(["/usr/bin/qgis_process.bin", "plugins", "enable", "stereo_refraction"],
                       env=env, capture_output=True, check=False, timeout=120)
        return subprocess.run(["/usr/bin/qgis_process.bin", *args], env=env,
                              capture_output=True, text=True, timeout=600)

    return run


@pytest.fixture(scope="session")
def recording_feedback(qgis_app):
    """A QgsProcessingFeedback class whose instances keep what they were told:
    ``warnings`` and ``infos`` (lists of str)."""
    from qgis.core import QgsProcessingFeedback

    class RecordingFeedback(QgsProcessingFeedback):
        def __init__(self):
            super().__init__()
            self.warnings = []
            self.infos = []

        def pushWarning(self, text):  # noqa: N802 (QGIS API)
            self.warnings.append(text)
            super().pushWarning(text)

        def pushInfo(self, text):  # noqa: N802 (QGIS API)
            self.infos.append(text)
            super().pushInfo(text)

    return RecordingFeedback


@pytest.fixture(scope="session")
def qapp(qgis_app):
    """pytest-qt's application is the QgsApplication."""
    return qgis_app


@pytest.fixture
def corrected_alike():
    """``check(sim, original, imported)``: correct a simulated pair's measured image
    coordinates (correction.correct_pair, raytrace) with two camera sets and assert
    that every point is corrected and the corrected points agree to 1 mm; returns
    both results."""
    import numpy as np

    from stereo_refraction.processing.core.correction import correct
    from stereo_refraction.processing.core.physics import refraction

    def check(sim, original, imported, tolerance_m=1e-3):
        opts = correct.Options(model=refraction.get_model("raytrace"))
        image = (sim["x1"], sim["y1"], sim["x2"], sim["y2"])
        out = []
        for cs in (original, imported):
            res = correct.correct_pair(cs.photos["L"], cs.photos["R"], cs.camera_of("L"),
                                       cs.camera_of("R"), opts, image=image)
            assert res["ok"].all()
            out.append(res)
        assert np.abs(out[0]["after"] - out[1]["after"]).max() < tolerance_m
        return out

    return check

@pytest.fixture(scope="session")
def helpers():
    """tests/test_qgis_correct.py as a module (its layer and camera-file helpers
    make_layer, write_cameras, base_params, run), loaded by path: test modules are not
    importable in pytest's importlib mode."""
    spec = importlib.util.spec_from_file_location(
        "qgis_correct_helpers", os.path.join(ROOT, "tests", "test_qgis_correct.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def metric_sim():
    """simulate_pair("metric_camera") over 13.4 E 52.5 N (tilt 0.5 deg, seed 1) by grid
    size, each simulated once per session."""
    from stereo_refraction.processing.core.simulation import simulate

    cache = {}

    def make(grid):
        if grid not in cache:
            cache[grid] = simulate.simulate_pair("metric_camera", center_lon=13.4,
                                                 center_lat=52.5, grid=grid, tilt_deg=0.5,
                                                 seed=1)
        return cache[grid]

    return make
