"""The Processing provider ``stereorefraction`` ("Stereo refraction")."""
from qgis.core import QgsProcessingProvider
from qgis.PyQt.QtGui import QIcon

from .algorithms.standard_points import StandardPointsAlgorithm
from .provider_paths import ICON



def algorithm_classes():
    """Every algorithm of the provider (imported here so a broken one fails loudly)."""
    classes = [StandardPointsAlgorithm]
    try:
        from .algorithms.refraction_profile import RefractionProfileAlgorithm
        classes.append(RefractionProfileAlgorithm)
    except ImportError as exc:  # pragma: no cover - only while being built
        if "refraction_profile" not in str(exc):
            raise
    try:
        from .algorithms.correct_points import CorrectPointsAlgorithm
        classes.append(CorrectPointsAlgorithm)
    except ImportError as exc:  # pragma: no cover
        if "correct_points" not in str(exc):
            raise
    try:
        from .algorithms.simulate_pair import SimulatePairAlgorithm
        classes.append(SimulatePairAlgorithm)
    except ImportError as exc:  # pragma: no cover
        if "simulate_pair" not in str(exc):
            raise
    return classes


class StereoRefractionProvider(QgsProcessingProvider):
    """Refraction, distortion and Earth-curvature corrections for stereo points."""

    def id(self):
        return "stereorefraction"

    def name(self):
        return "Stereo refraction"

    def longName(self):
        return "Stereo refraction: atmospheric refraction and lens distortion corrections"

    def icon(self):
        return QIcon(ICON)

    def svgIconPath(self):
        return ICON

    def loadAlgorithms(self):
        for cls in algorithm_classes():
            self.addAlgorithm(cls())
