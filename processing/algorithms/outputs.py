"""Output safety of an algorithm run: nothing lost, never on the input, no half outputs.

An :class:`OutputGuard` is made before the first output exists:

* :meth:`OutputGuard.check` refuses a destination that is one of the inputs (the same
  file after resolving links and ``|layername=`` suffixes) or another destination, and
  one that cannot be written (missing or read-only folder, a folder in the file's
  place, a read-only file), naming the parameter;
* :meth:`OutputGuard.parameters` points each file sink at a temporary name beside
  its destination (``.<stem>.partial-<pid>-<n><ext>``, a GeoPackage's layer keeping the
  destination's name after the run), and :meth:`OutputGuard.report_path` gives the same for a file
  destination, so a killed run (kill -9) leaves only ``.partial-`` files, never a
  file under the name the user asked for;
* :meth:`OutputGuard.commit` renames every file of a temporary output (with its
  sidecars: .shx .dbf .prj .cpg .qix, -journal -wal -shm, ...) to its destination at
  the end of a successful run; :meth:`OutputGuard.abort` removes everything the run
  created after a failure or a cancel.

A table of a GeoPackage (``ogr:dbname='<file>' table="<name>" (geom)``, QGIS's "Save
to GeoPackage…") is written as a temporary table ``<name>_partial_<pid>_<n>`` of that
file; :meth:`OutputGuard.commit` drops the old table of that name (only then) and
renames the temporary one, :meth:`OutputGuard.abort` drops it (and the file, when the
run created it).  The input's file is refused as a destination, whatever the table.
Other destinations that are not plain files (``memory:``, ``TEMPORARY_OUTPUT``,
``postgres://`` URIs) are written in place.

:func:`fields_with` gives the output fields: the input's fields, then the added ones.
The added fields are the algorithm's public contract and keep their names; an input
field of the same name (compared case-insensitively, as GeoPackage and Shapefile do)
survives renamed with the suffix ``_in`` (``_in2``... when that is taken too).
"""
import glob
import os
import tempfile

from qgis.core import (QgsField, QgsFields, QgsProcessing, QgsProcessingException,
                       QgsProcessingOutputLayerDefinition, QgsProperty)

#: the suffix of an input field renamed because an added field has its name
CLASH_SUFFIX = "_in"
#: the files of a Shapefile besides the .shp
SHAPEFILE_SIDECARS = (".shp", ".shx", ".dbf", ".prj", ".cpg", ".qix", ".sbn", ".sbx", ".qmd")
#: SQLite's companions of a GeoPackage being written
JOURNALS = ("-journal", "-wal", "-shm")


def file_of(destination):
    """The file (absolute, links resolved) of a destination or layer source string,
    without ``|layername=...``; None for a destination that is no plain file."""
    if destination is None:
        return None
    text = str(destination).strip()
    if not text or text == QgsProcessing.TEMPORARY_OUTPUT:
        return None
    if text.startswith("ogr:") or "://" in text or text.startswith("memory:") or \
            "dbname=" in text:
        return None
    path = text.split("|")[0]
    return os.path.realpath(os.path.expanduser(path))


def table_of(destination):
    """(file, table, geometry column) of a table destination in a GeoPackage that may
    hold others: ``ogr:dbname='<file>' table="<name>" (geom)`` (what QGIS's "Save to
    GeoPackage…" gives) or ``<file>.gpkg|layername=<name>`` (a layer source's form,
    which QGIS 3.22 would write as a file of that literal name); the file absolute with
    links resolved; None for anything else."""
    text = str(destination or "").strip()
    if text.startswith("ogr:"):
        from qgis.core import QgsDataSourceUri

        uri = QgsDataSourceUri(text[4:])
        if not uri.database() or not uri.table():
            return None
        return (os.path.realpath(os.path.expanduser(uri.database())), uri.table(),
                uri.geometryColumn() or "geom")
    name = _layer_name_given(text)
    path = text.split("|")[0]
    if name and path.lower().endswith(".gpkg") and "://" not in path:
        return os.path.realpath(os.path.expanduser(path)), name, "geom"
    return None


def _layer_name_given(source):
    parts = str(source).split("|layername=")
    return parts[1].split("|")[0] if len(parts) > 1 else None


def same_file(a, b):
    """True when the two paths are one file (realpath or, when both exist, inode)."""
    if a is None or b is None:
        return False
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def writable_problem(path):
    """Why ``path`` cannot be written as a new or replaced file, or None."""
    folder = os.path.dirname(path) or os.curdir
    if not os.path.isdir(folder):
        return f"the folder {folder} does not exist"
    if not os.access(folder, os.W_OK | os.X_OK):
        return f"the folder {folder} is not writable"
    if os.path.isdir(path):
        return f"{path} is a folder"
    if os.path.exists(path) and not os.access(path, os.W_OK):
        return f"{path} is read-only"
    try:    # permissions do not tell everything (read-only mounts, special folders)
        handle, probe = tempfile.mkstemp(prefix=".probe-", dir=folder)
    except OSError as exc:
        return f"the folder {folder} is not writable ({exc.strerror})"
    os.close(handle)
    os.remove(probe)
    return None


def static_sink(value, context):
    """(destination string, definition or None) of a sink parameter value."""
    if isinstance(value, QgsProcessingOutputLayerDefinition):
        sink = value.sink
        if sink.propertyType() == QgsProperty.Type.StaticProperty:
            return str(sink.staticValue()), value
        return str(sink.valueAsString(context.expressionContext())[0]), value
    if isinstance(value, QgsProperty):
        return str(value.valueAsString(context.expressionContext())[0]), None
    return (None if value is None else str(value)), None


class _Output:
    def __init__(self, name, final, is_sink):
        self.name = name
        self.final = final            # the user's destination string
        self.file = file_of(final)    # its file, or None when not a plain file
        self.is_sink = is_sink
        self.temp = None              # temporary file, or None when written in place
        self.layer = ""               # |layername=... of the destination
        table = table_of(final) if is_sink else None
        #: a table destination in a GeoPackage (table_of): written as a temporary
        #: table of that file, renamed at the end (``temp_table``)
        self.table = table[1] if table else None
        self.geometry_column = table[2] if table else None
        if table:
            self.file = table[0]
        self.temp_table = None
        self.file_existed = bool(self.file) and os.path.exists(self.file)



class OutputGuard:
    """The outputs of one run (see the module docstring).

    ``inputs``: {parameter name: layer source or file path} of everything the run
    reads; ``sinks``: feature sink parameter names; ``files``: {parameter name:
    destination path} of file destinations the algorithm writes itself.
    """
    _counter = 0

    def __init__(self, parameters, context, inputs, sinks=(), files=None):
        self.context = context
        self._parameters = dict(parameters)
        self.inputs = {k: file_of(v) for k, v in inputs.items() if file_of(v)}
        self.outputs = []
        for name in sinks:
            dest, _ = static_sink(parameters.get(name), context)
            if dest:
                self.outputs.append(_Output(name, dest, True))
        for name, dest in (files or {}).items():
            if dest:
                self.outputs.append(_Output(name, str(dest), False))

    # ------------------------------------------------------------------ checks
    def check(self):
        """Raise QgsProcessingException before anything is written when a destination
        is an input, another destination, or cannot be written."""
        files = [o for o in self.outputs if o.file]
        for o in files:
            for name, path in self.inputs.items():
                if same_file(o.file, path):
                    raise QgsProcessingException(
                        f"{o.name}: {o.final} is the input {name} ({path}); choose another "
                        f"file: the input is never written over")
        for i, a in enumerate(files):
            for b in files[i + 1:]:
                if same_file(a.file, b.file) and not (a.table and b.table
                                                      and a.table != b.table):
                    raise QgsProcessingException(
                        f"{a.name} and {b.name} are the same file ({a.file}); give each "
                        "output its own file")
        for o in files:
            problem = writable_problem(o.file)
            if problem:
                raise QgsProcessingException(f"{o.name}: cannot write {o.final}: {problem}")

    # ------------------------------------------------------------------ temporary names
    def _temp_for(self, o):
        OutputGuard._counter += 1
        folder, base = os.path.split(o.file)
        stem, ext = os.path.splitext(base)
        o.temp = os.path.join(folder, f"{stem}.partial-{os.getpid()}-{OutputGuard._counter}"
                                      f"{ext}")
        parts = o.final.split("|layername=")
        o.layer = parts[1].split("|")[0] if len(parts) > 1 else ""
        return o.temp, (o.layer or stem)

    def _temp_table_for(self, o):
        """The destination string with the table renamed to a temporary one."""
        from qgis.core import QgsDataSourceUri

        OutputGuard._counter += 1
        o.temp_table = f"{o.table}_partial_{os.getpid()}_{OutputGuard._counter}"
        uri = QgsDataSourceUri()
        uri.setDatabase(o.file)
        uri.setDataSource("", o.temp_table, o.geometry_column)
        return "ogr:" + uri.uri(False)

    def parameters(self):
        """The parameters with every file sink pointed at its temporary name."""
        params = dict(self._parameters)
        for o in self.outputs:
            if not (o.is_sink and o.file):
                continue
            if o.table:
                dest = self._temp_table_for(o)
            elif "|layername=" in o.final and os.path.exists(o.file):
                continue    # a layer added to an existing file: written in place
            else:
                dest, _ = self._temp_for(o)
            value = params.get(o.name)
            if isinstance(value, QgsProcessingOutputLayerDefinition):
                new = QgsProcessingOutputLayerDefinition(dest, value.destinationProject)
                new.destinationName = value.destinationName
                new.createOptions = value.createOptions
                params[o.name] = new
            else:
                params[o.name] = dest
        return params

    def report_path(self, name):
        """The temporary path to write the file destination ``name`` to (None when
        the run has no such output)."""
        for o in self.outputs:
            if o.name == name and not o.is_sink:
                if o.file is None:
                    return o.final
                return o.temp or self._temp_for(o)[0]
        return None

    def _partials(self, o):
        if not o.temp:
            return []
        stem = glob.escape(os.path.splitext(o.temp)[0])
        return sorted(set(glob.glob(stem + ".*") + glob.glob(glob.escape(o.temp) + "-*")))

    # ------------------------------------------------------------------ end of run
    def commit(self, results):
        """Rename the temporary outputs to their destinations; returns ``results``
        with the destinations and fixes the layers QGIS loads on completion."""
        load = dict(self.context.layersToLoadOnCompletion())
        for o in self.outputs:
            if o.temp_table:
                self._commit_table(o, results, load)
            if not o.temp:
                continue
            partials = self._partials(o)
            if not partials:
                continue
            final_stem = os.path.splitext(o.file)[0]
            temp_stem = os.path.splitext(o.temp)[0]
            # the old destination and its sidecars go: a stale .qix or .cpg of an
            # earlier run must not sit beside the new file
            tails = {part[len(temp_stem):] for part in partials}
            if o.file.lower().endswith(".shp"):
                tails |= set(SHAPEFILE_SIDECARS)
            for old in {final_stem + t for t in tails} | {o.file + t for t in JOURNALS}:
                _remove(old)
            for part in partials:
                tail = part[len(temp_stem):]
                os.replace(part, final_stem + tail)
            for key in list(load):
                if file_of(key) == os.path.realpath(o.temp):
                    load[o.final] = load.pop(key)
            if o.name in results:
                results[o.name] = o.final
        self.context.setLayersToLoadOnCompletion(load)
        return results

    def _commit_table(self, o, results, load):
        """Replace the destination table by the temporary one (the old table goes only
        now, after a successful run)."""
        ds = _open(o.file)
        if ds is None or ds.GetLayerByName(o.temp_table) is None:
            raise QgsProcessingException(f"{o.name}: the temporary table {o.temp_table} "
                                         f"of {o.file} is missing; nothing was replaced")
        for k in range(ds.GetLayerCount()):
            if ds.GetLayer(k).GetName() == o.table:
                ds.DeleteLayer(k)
                break
        layer = ds.GetLayerByName(o.temp_table)
        if hasattr(layer, "Rename"):                       # GDAL >= 3.5
            layer.Rename(o.table)
        else:
            ds.ExecuteSQL(f'ALTER TABLE "{o.temp_table}" RENAME TO "{o.table}"')
        ds = None
        for key in list(load):
            if o.temp_table in key:
                load[key.replace(o.temp_table, o.table)] = load.pop(key)
        if o.name in results:
            results[o.name] = f"{o.file}|layername={o.table}"

    def _abort_table(self, o):
        if not o.file_existed:
            for part in [o.file] + [o.file + j for j in JOURNALS]:
                _remove(part)
            return
        ds = _open(o.file)
        if ds is None:
            return
        for k in range(ds.GetLayerCount()):
            if ds.GetLayer(k).GetName() == o.temp_table:
                ds.DeleteLayer(k)
                break
        ds = None

    def abort(self):
        """Remove everything the run created (temporary outputs and their sidecars,
        temporary tables)."""
        for o in self.outputs:
            if o.temp_table:
                self._abort_table(o)
            for part in self._partials(o):
                _remove(part)

    def temporary_files(self):
        """Every temporary file of the run that exists now (for tests and logs)."""
        return [p for o in self.outputs for p in self._partials(o)]


def sidecars_of(path):
    """``path`` and SQLite's journals beside it, those that exist."""
    return [p for p in [path] + [path + j for j in JOURNALS] if os.path.exists(p)]


def _open(path, update=True):
    """The GDAL vector dataset ``path`` (opened for update), or None."""
    from ..core.osgeo_mode import gdal_osr

    gdal, _ = gdal_osr()
    try:
        return gdal.OpenEx(path, gdal.OF_VECTOR | (gdal.OF_UPDATE if update else 0))
    except RuntimeError:
        return None


def _remove(path):
    try:
        os.remove(path)
    except OSError:
        pass


def fields_with(source_fields, added_fields, suffix=CLASH_SUFFIX):
    """(fields, renamed): the input's fields, then ``added_fields``; an input field
    whose name an added field has (case-insensitively) is renamed ``<name><suffix>``
    (then ``<suffix>2``, ...), ``renamed`` lists (old, new) names."""
    reserved = {added_fields.at(i).name().lower() for i in range(added_fields.count())}
    taken = {source_fields.at(i).name().lower() for i in range(source_fields.count())}
    taken |= reserved
    out = QgsFields()
    renamed = []
    for i in range(source_fields.count()):
        field = QgsField(source_fields.at(i))
        name = field.name()
        if name.lower() in reserved:
            new, k = name + suffix, 1
            while new.lower() in taken:
                k += 1
                new = f"{name}{suffix}{k}"
            taken.add(new.lower())
            field.setName(new)
            renamed.append((name, new))
        out.append(field)
    for i in range(added_fields.count()):
        out.append(added_fields.at(i))
    return out, renamed


def clash_warning(output, renamed):
    """The warning naming the input fields renamed in ``output`` (None when none)."""
    if not renamed:
        return None
    pairs = ", ".join(f"{a} -> {b}" for a, b in renamed)
    return (f"{output}: input field(s) renamed because the algorithm writes fields of "
            f"the same name: {pairs}")
