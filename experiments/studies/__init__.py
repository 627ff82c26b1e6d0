"""Studies run as scripts (``python -m mybot.experiments.studies.NAME``), outside the ``mybot``
command."""
