"""Mission planning from orthophotos and ground-station missions (``landmark make``, ``mission import``).

Pure computation (georeference fits, street widths, landmark scores, point search) is kept apart from
file I/O (orthophoto readers, CSV, QGroundControl files, writers):

- :mod:`.georef` fits a local NED grid to a georeferenced raster and resamples it north-up;
- :mod:`.orthophoto` reads GeoTIFFs (rasterio, the ``geo`` extra) and PNG/JPEG with a known GSD;
- :mod:`.waypoints_csv` reads and writes ``WPS.csv`` (FORMATS.md section 5);
- :mod:`.street_width` measures a street's carriageway width from its cross profile;
- :mod:`.prep` is what the ratings look at on a real orthophoto: local contrast normalisation,
  kerb-like straight edges, the kerb pair of a street of known width;
- :mod:`.scoring` rates a point as a landmark (borders, NCC uniqueness, localisation, texture);
- :mod:`.search` proposes better points nearby (``--suggest``) and picks landmarks along a path (``--auto``);
- :mod:`.qgc` parses QGroundControl ``.plan`` and WPL 110 ``.waypoints`` files;
- :mod:`.make` runs ``landmark make`` end to end and writes the mission, templates and preview.
"""
