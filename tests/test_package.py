"""The plugin package obeys the plugins.qgis.org rules (no QGIS needed)."""
import configparser
import os
import subprocess
import sys
import zipfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
REQUIRED = ["name", "qgisMinimumVersion", "description", "about", "version", "author",
            "email", "repository"]


def metadata():
    cp = configparser.ConfigParser()
    cp.read(os.path.join(ROOT, "metadata.txt"), encoding="utf-8")
    return cp["general"]


def test_metadata_has_the_required_keys():
    md = metadata()
    for key in REQUIRED:
        assert md.get(key, "").strip(), key
    assert md["qgisMinimumVersion"] == "3.22"
    assert md["hasProcessingProvider"] == "yes"
    assert md["icon"].endswith(".svg") and os.path.exists(os.path.join(ROOT, md["icon"]))
    assert os.path.exists(os.path.join(ROOT, "LICENSE"))
    assert "GPL" in md["license"]


def test_zip_has_one_top_folder_and_no_tests_or_caches(tmp_path):
    target = tmp_path / "pkg.zip"
    # a stray cache must not be packed
    os.makedirs(os.path.join(ROOT, "processing", "__pycache__"), exist_ok=True)
    subprocess.run([sys.executable, os.path.join(ROOT, "tools", "make_zip.py"), str(target)],
                   check=True, capture_output=True)
    names = zipfile.ZipFile(target).namelist()
    assert {n.split("/")[0] for n in names} == {"stereo_refraction"}
    for required in ("stereo_refraction/__init__.py", "stereo_refraction/metadata.txt",
                     "stereo_refraction/LICENSE", "stereo_refraction/processing/provider.py",
                     "stereo_refraction/resources/icon.svg"):
        assert required in names
    assert not [n for n in names if "/tests/" in n or "__pycache__" in n or n.endswith(".pyc")
                or "/.git" in n or "/build/" in n]
    init = zipfile.ZipFile(target).read("stereo_refraction/__init__.py").decode()
    assert "def classFactory(iface)" in init
