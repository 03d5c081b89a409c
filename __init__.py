"""Stereo Refraction: QGIS plugin entry point (classFactory only)."""


def classFactory(iface):  # noqa: N802 (QGIS API name)
    """Return the plugin instance; ``iface`` is None under qgis_process."""
    from .plugin.plugin import StereoRefractionPlugin

    return StereoRefractionPlugin(iface)
