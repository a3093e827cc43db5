"""File formats: the only place where file units, Euler sequences and text exist.

* :mod:`~hexcal.io.units`: units and conventions of a file, converted to SI once;
* :mod:`~hexcal.io.model_file`: the model TOML;
* :mod:`~hexcal.io.tables`, :mod:`~hexcal.io.measurement_file`: CSV measurements, poses, legs;
* :mod:`~hexcal.io.results`: ``result.json`` and the ``[calibration]`` record;
* :mod:`~hexcal.io.controllers`: controller and exchange formats (LinuxCNC, C header, JSON);
* :mod:`~hexcal.io.atomic`: atomic writes.
"""
