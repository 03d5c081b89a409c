# Stereo Refraction — make targets.  QGIS is built for the system Python: use
# /usr/bin/python3 and Debian's pytest-3, never the python3 first on PATH.
PY        := /usr/bin/python3
PYTEST    := /usr/bin/pytest-3
VERSION   := $(shell sed -n 's/^version=//p' metadata.txt)
PROFILE   ?= default
QGIS_PROFILE_PLUGINS ?= $(HOME)/.local/share/QGIS/QGIS3/profiles/$(PROFILE)/python/plugins
export QT_QPA_PLATFORM := offscreen

APT_PACKAGES := qgis python3-qgis qgis-providers gdal-bin python3-gdal \
	python3-geographiclib python3-numpy python3-pytest python3-pytestqt \
	python3-hypothesis python3-matplotlib python3-opencv python3-pyflakes \
	python3-dask python3-distributed python3-numba chromium xauth
CHECK := $(PY) -c "import qgis.core, osgeo.osr, geographiclib, numpy, pytest, pytestqt, hypothesis, matplotlib, cv2, pyflakes, distributed, numba" 2>/dev/null \
	&& test -x /usr/bin/qgis_process.bin && test -x /usr/bin/chromium

.PHONY: setup ensure test test-qgis340 apt-packages demo bench help zip release-check deploy undeploy lint clean

setup:  ## install everything on a fresh Debian 12 machine (idempotent, quick when done)
	@if $(CHECK); then echo "setup: everything is installed"; else \
	  echo "setup: installing $(APT_PACKAGES)"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq --no-install-recommends $(APT_PACKAGES); \
	  $(CHECK) || { echo "setup: something is still missing" >&2; exit 1; }; fi

ensure:
	@$(CHECK) || $(MAKE) --no-print-directory setup

test: ensure  ## the test suite (core tests without QGIS, QGIS tests offscreen)
	$(PYTEST)

test-qgis340:  ## the same suite on QGIS 3.40 LTR, in a cached Debian 13 root (needs root)
	@bash tools/test_qgis340.sh

apt-packages:  # make setup's package list, for tools/test_qgis340.sh
	@echo $(APT_PACKAGES)

demo: ensure  ## the main job on built-in data, through qgis_process
	@bash tools/demo.sh

bench: ensure  ## benchmarks (not tests): writes build/bench/summary.json
	@bash tools/bench.sh

help:  ## docs/help/<algorithm>.html and docs/outputs.md from resources/help/*.json
	@$(PY) tools/make_help.py

zip:  ## dist/stereo_refraction-$(VERSION).zip for plugins.qgis.org (checked)
	@$(PY) tools/make_zip.py dist/stereo_refraction-$(VERSION).zip
	@$(PY) tools/check_metadata.py dist/stereo_refraction-$(VERSION).zip

release-check:  ## the zip as plugins.qgis.org will take it: release values filled
	@$(PY) tools/make_zip.py dist/stereo_refraction-$(VERSION).zip
	@$(PY) tools/check_metadata.py --release dist/stereo_refraction-$(VERSION).zip

deploy:  ## link this folder into a QGIS profile (PROFILE=default)
	@mkdir -p "$(QGIS_PROFILE_PLUGINS)"
	@ln -sfn "$(CURDIR)" "$(QGIS_PROFILE_PLUGINS)/stereo_refraction"
	@echo "linked $(QGIS_PROFILE_PLUGINS)/stereo_refraction -> $(CURDIR); enable it in Plugins > Manage"

undeploy:
	@rm -f "$(QGIS_PROFILE_PLUGINS)/stereo_refraction"

lint: ensure  ## pyflakes and the house rules
	@$(PY) -m pyflakes __init__.py plugin processing tests tools
	@! grep -rEn "^\s*(from|import) +(qgis|PyQt5)" processing/core || { echo "processing/core must not import qgis" >&2; exit 1; }
	@! grep -rEn "^\s*(from|import) +PyQt5" --include=*.py __init__.py plugin processing || { echo "import Qt through qgis.PyQt" >&2; exit 1; }
	@test ! -e tests/__init__.py || { echo "tests/__init__.py would shadow QGIS's processing" >&2; exit 1; }
	@echo "lint: clean"

clean:
	rm -rf build dist .hypothesis
