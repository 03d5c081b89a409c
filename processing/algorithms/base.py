"""Shared plumbing of the provider's algorithms (not an algorithm itself).

Help is data (``resources/help/<name>.json``, see ``processing/help.py``): every
parameter an algorithm adds goes through :meth:`StereoAlgorithm.addParameter`, which
applies its help text, advanced flag, bounds, decimals and the conventional field
name of a field picker, so initAlgorithm stays a plain list of parameters.
"""
import os

from qgis.core import (QgsFeature, QgsFeatureSink, QgsFields,
                       QgsProcessingAlgorithm, QgsProcessingException,
                       QgsProcessingParameterDefinition, QgsProcessingParameterEnum,
                       QgsProcessingParameterField, QgsProcessingParameterNumber, QgsWkbTypes)
from qgis.PyQt.QtCore import QCoreApplication, QUrl
from qgis.PyQt.QtGui import QIcon

from .. import help as help_data
from ..provider_paths import ICON
from .compat import make_field


def apply_help(param, entry):
    """Apply one parameter's help data (``processing/help.py``) to ``param``."""
    if isinstance(param, QgsProcessingParameterNumber):
        if "min" in entry:
            param.setMinimum(float(entry["min"]))
        if "max" in entry:
            param.setMaximum(float(entry["max"]))
        if "decimals" in entry:
            meta = dict(param.metadata())
            wrapper = dict(meta.get("widget_wrapper") or {})
            wrapper["decimals"] = int(entry["decimals"])
            meta["widget_wrapper"] = wrapper
            param.setMetadata(meta)
    if entry.get("advanced"):
        param.setFlags(param.flags() | QgsProcessingParameterDefinition.Flag.FlagAdvanced)
    if entry.get("gui_default") and isinstance(param, QgsProcessingParameterField):
        # the dialog selects the field only when the layer has it; scripts and
        # qgis_process see no default and keep their behaviour
        param.setGuiDefaultValueOverride(entry["gui_default"])
    default = param.defaultValue()
    names = None
    if isinstance(param, QgsProcessingParameterEnum):
        names = param.options()
        if isinstance(default, int) and not param.usesStaticStrings():
            default = names[default]
    if not entry:
        return
    param.setHelp(help_data.parameter_text(
        entry, default, bool(param.flags() & QgsProcessingParameterDefinition.Flag.FlagOptional),
        names))


def enum_value(param, value):
    """A static-string enumeration's value given as its number (what ``qgis_process
    help`` advertises) turned into its name; other values unchanged."""
    options = param.options()
    if isinstance(value, bool):
        return value
    if isinstance(value, int) and 0 <= value < len(options):
        return options[value]
    if isinstance(value, str) and value.strip().isdigit() and value.strip() not in options:
        i = int(value.strip())
        if 0 <= i < len(options):
            return options[i]
    return value


class StereoAlgorithm(QgsProcessingAlgorithm):
    """Base: translation, icon, group, and help from ``resources/help/<name>.json``."""

    def tr(self, text):
        return QCoreApplication.translate(type(self).__name__, text)

    def icon(self):
        return QIcon(ICON)

    def svgIconPath(self):
        return ICON

    def group(self):
        return self.tr("Stereo refraction")

    def groupId(self):
        return "stereorefraction"

    def help_entry(self, param_id):
        """The help data of parameter ``param_id`` ({} when there is none)."""
        return help_data.load(self.name()).get("parameters", {}).get(param_id, {})

    def addParameter(self, param, createOutput=True):  # noqa: N802,N803 (QGIS API)
        """Add ``param`` with its help data applied (help, advanced, bounds, decimals,
        field-picker default)."""
        apply_help(param, self.help_entry(param.name()))
        return super().addParameter(param, createOutput)

    def addOutput(self, output):  # noqa: N802 (QGIS API)
        entry = help_data.load(self.name()).get("outputs", {}).get(output.name(), {})
        if entry.get("label"):
            output.setDescription(entry["label"])
        return super().addOutput(output)

    def shortHelpString(self):
        return help_data.summary_text(self.name())

    def helpUrl(self):
        """The algorithm's own help, shipped with the plugin (``docs/help``); written
        from the help data when the plugin has none for it yet."""
        path = os.path.join(help_data.DOCS_HELP_DIR, self.name() + ".html")
        if not os.path.exists(path):
            import tempfile

            folder = os.path.join(tempfile.gettempdir(), "stereo_refraction_help")
            os.makedirs(folder, exist_ok=True)
            path = os.path.join(folder, self.name() + ".html")
            with open(path, "w", encoding="utf-8") as handle:
                handle.write(self.help_html())
        return QUrl.fromLocalFile(path).toString()

    def help_html(self):
        """The full HTML help, from the same data as the tooltips."""
        params = [(p.name(), p.description(), p.help(),
                   bool(p.flags() & QgsProcessingParameterDefinition.Flag.FlagAdvanced))
                  for p in self.parameterDefinitions()]
        outputs = [(o.name(), o.description()) for o in self.outputDefinitions()]
        return help_data.html_page(self.name(), self.displayName(), params, outputs)

    def parameterAsEnumString(self, parameters, name, context):  # noqa: N802 (QGIS API)
        """As QGIS's, and a static-string enumeration also takes its option's number."""
        param = self.parameterDefinition(name)
        if isinstance(param, QgsProcessingParameterEnum) and param.usesStaticStrings() \
                and name in parameters:
            parameters = dict(parameters)
            parameters[name] = enum_value(param, parameters[name])
        return super().parameterAsEnumString(parameters, name, context)

    def parameterAsSink(self, parameters, name, context, fields, *args, **kwargs):  # noqa: N802
        """As QGIS's, with two helps: a .csv gets the geometry as X, Y, Z columns
        (GDAL's GEOMETRY=AS_XYZ, unless the caller gives layer options), and the fields
        a Shapefile will cut to 10 characters are remembered to be reported."""
        path = self.parameterAsOutputLayer(parameters, name, context) or ""
        target = path.split("|")[0].lower()
        geometry = args[0] if args else kwargs.get("geometryType", QgsWkbTypes.Type.NoGeometry)
        # GDAL 3.10 refuses GEOMETRY=AS_XYZ for a table without geometry
        if target.endswith(".csv") and len(args) < 6 and "layerOptions" not in kwargs \
                and geometry != QgsWkbTypes.Type.NoGeometry:
            kwargs["layerOptions"] = ["GEOMETRY=AS_XYZ"]
        sink, dest = super().parameterAsSink(parameters, name, context, fields, *args, **kwargs)
        cut = [f.name() for f in fields if len(f.name()) > 10]
        if target.endswith(".shp") and cut:
            self._notes = getattr(self, "_notes", [])
            self._notes.append(
                f"{self.parameterDefinition(name).description()}: a Shapefile keeps 10 "
                f"characters of a field name; cut: {', '.join(cut)} (docs/outputs.md lists "
                "the full names; choose GeoPackage to keep them)")
        self._sinks = getattr(self, "_sinks", [])
        self._sinks.append((name, dest))
        return sink, dest

    def postProcessAlgorithm(self, context, feedback):  # noqa: N802 (QGIS API)
        """Report the Shapefile field names that were cut; in the desktop, style the
        outputs loaded into the project and leave out optional outputs that stayed
        empty (an empty "Rejected points" layer)."""
        for note in getattr(self, "_notes", []):
            feedback.pushWarning(note)
        from . import styles

        styles.prepare_loading(self, context, getattr(self, "_sinks", []), feedback)
        self._notes, self._sinks = [], []
        return {}

    def preprocessParameters(self, parameters):  # noqa: N802 (QGIS API)
        """Enumerations accept their numbers as well as their names."""
        out = dict(parameters)
        for param in self.parameterDefinitions():
            if isinstance(param, QgsProcessingParameterEnum) and param.usesStaticStrings() \
                    and param.name() in out:
                out[param.name()] = enum_value(param, out[param.name()])
        return out

    def createInstance(self):
        return type(self)()

    def _add(self, param, help_text):
        """Add a parameter with its help text (shown in the dialog's tooltips)."""
        param.setHelp(self.tr(help_text))
        self.addParameter(param)

    def _read(self, parameters, context):
        """Read and validate the parameters (subclasses); raise QgsProcessingException
        naming the parameter when one is wrong."""
        return {}

    def load_camera_file(self, path, name="CAMERAS"):
        """The CameraSet of the camera file ``path`` given as parameter ``name``;
        QgsProcessingException naming the parameter (label and id) when there is none
        or it cannot be read (the message gives the JSON path or XML element)."""
        from ..core.formats import cameras

        label = f"{self.parameterDefinition(name).description()} ({name})"
        if not path:
            raise QgsProcessingException(f"{label}: no file given")
        try:
            return cameras.load_cameras(path)
        except (cameras.CameraFileError, ValueError) as exc:
            raise QgsProcessingException(f"{label}: {exc}") from None

    def write_table(self, parameters, name, context, columns, rows, int_columns=()):
        """Write ``rows`` (dicts keyed by ``columns``) to the table sink ``name`` (no
        geometry; double columns, ``int_columns`` integer; None is NULL).  Returns
        the destination id."""
        fields = QgsFields()
        for col in columns:
            fields.append(make_field(col, int if col in int_columns else float))
        sink, dest_id = self.parameterAsSink(parameters, name, context, fields,
                                             QgsWkbTypes.Type.NoGeometry)
        if sink is None:
            raise QgsProcessingException(self.invalidSinkError(parameters, name))
        features = []
        for row in rows:
            feature = QgsFeature(fields)
            feature.setAttributes([row[c] for c in columns])
            features.append(feature)
        if not sink.addFeatures(features, QgsFeatureSink.Flag.FastInsert):
            raise QgsProcessingException(f"{name}: writing failed: {sink.lastError()}")
        return dest_id

    def checkParameterValues(self, parameters, context):  # noqa: N802 (QGIS API)
        """Reject bad values before the run, with the message of ``_read``."""
        parameters = self.preprocessParameters(parameters)
        for param in self.parameterDefinitions():
            message = self._enum_problem(param, parameters.get(param.name()))
            if message:
                return False, message
        try:
            self._read(parameters, context)
        except QgsProcessingException as exc:
            return False, str(exc)
        return super().checkParameterValues(parameters, context)

    @staticmethod
    def _enum_problem(param, value):
        """A readable message for an enumeration value that is not one of its options."""
        if not isinstance(param, QgsProcessingParameterEnum) or not param.usesStaticStrings():
            return ""
        if value is None or value == "" or param.checkValueIsAcceptable(value):
            return ""
        options = param.options()
        listed = ", ".join(f"{o} ({i})" for i, o in enumerate(options))
        return (f"{param.description()} ({param.name()}): {value!r} is not one of its "
                f"options: {listed}")


def require_positive(name, label, value):
    """Raise a QgsProcessingException naming the parameter unless value > 0."""
    if not value > 0:
        raise QgsProcessingException(f"{label} ({name}) must be greater than 0, got {value:g}")


def require_non_negative(name, label, value):
    if not value >= 0:
        raise QgsProcessingException(f"{label} ({name}) must not be negative, got {value:g}")


#: the highest terrain on Earth is 8.85 km, the highest photogrammetric orbits below
#: 1000 km; a value beyond these in a km parameter is a value in metres
HIGHEST_GROUND_KM = 9.0
HIGHEST_CAMERA_KM = 5000.0


def require_height_km(name, label, value_km, highest_km):
    """A height parameter in km: refuse a value that can only be metres, saying so."""
    if value_km > highest_km:
        raise QgsProcessingException(
            f"{label} ({name}) is in kilometres: {value_km:g} km is above any "
            f"{'terrain' if highest_km <= HIGHEST_GROUND_KM else 'photogrammetric orbit'} "
            f"(at most {highest_km:g} km). Was it metres? {value_km:g} m = "
            f"{value_km / 1000:g} km.")
